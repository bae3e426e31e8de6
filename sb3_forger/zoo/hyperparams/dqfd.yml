# DQfD baseline (Hester et al. 2018) in rl-zoo3's format: ForgERDQN with `buffer_mode: dqfd`, one prioritized buffer
# in which the demonstrations are kept for the whole of training (with the eps_demo priority bonus) instead of being
# forgotten, so there is no demo_ratio:
#   python -m sb3_forger.zoo.train --algo dqfd --env LunarLander-v2
# Every entry mirrors zoo_hyperparams/forger_dqn.yml (same demonstrations, imitating phase, loss, exploration and
# network), so the two differ only in how the demonstrations are sampled. `demonstrations` names a dataset of
# sb3_forger.datasets (recorded on first use into $SB3_FORGER_DATA or ~/.cache/sb3_forger/demonstrations) or a path.

CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  demonstrations: cartpole-high
  pretrain_steps: 2000
  buffer_mode: dqfd
  learning_rate: !!float 1e-3
  batch_size: 64
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 500
  train_freq: 4
  gradient_steps: 2
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(net_arch=[256, 256])"

MountainCar-v0:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  demonstrations: mountaincar-high
  pretrain_steps: 3000
  buffer_mode: dqfd
  learning_rate: !!float 1e-3
  batch_size: 64
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 500
  train_freq: 4
  gradient_steps: 2
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(net_arch=[256, 256])"

Acrobot-v1:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  demonstrations: acrobot-high
  pretrain_steps: 3000
  buffer_mode: dqfd
  learning_rate: !!float 6.3e-4
  batch_size: 64
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 500
  train_freq: 4
  gradient_steps: 2
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(net_arch=[256, 256])"

LunarLander-v2:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  demonstrations: lunarlander-high
  pretrain_steps: 5000
  buffer_mode: dqfd
  learning_rate: !!float 6.3e-4
  batch_size: 64
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 1000
  train_freq: 4
  gradient_steps: 2
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(net_arch=[256, 256])"

# continuous LunarLander driven through the 4 discrete LunarLander actions; the demonstrations are the continuous
# expert's, relabelled to the nearest of the 4 actions
sb3_forger/LunarLanderContinuousDiscretized-v0:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  demonstrations: lunarlandercontinuous-high
  pretrain_steps: 5000
  buffer_mode: dqfd
  learning_rate: !!float 6.3e-4
  batch_size: 64
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 1000
  train_freq: 4
  gradient_steps: 2
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(net_arch=[256, 256])"

# CarRacing from pixels (96x96 RGB) with 4 actions; the paper's visual set: noisy layers, target period 10,000
sb3_forger/CarRacingDiscretized-v0:
  n_timesteps: !!float 2e5
  policy: 'CnnPolicy'
  demonstrations: carracing-high
  pretrain_steps: 10000
  buffer_mode: dqfd
  learning_rate: !!float 1e-4
  batch_size: 32
  buffer_size: 100000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 10000
  train_freq: 4
  gradient_steps: 1
  exploration_initial_eps: 0.1
  exploration_final_eps: 0.01
  exploration_decay: 0.99
  policy_kwargs: "dict(noisy=True)"
