# ForgERDQN with a constant demo share of 0.5 (the paper's "fixed ratio" ablation): two buffers as in ForgER, but every
# batch is half demonstrations for the whole of training, nothing is forgotten:
#   python -m sb3_forger.zoo.train --algo forger_dqn --env LunarLander-v2 -conf zoo_hyperparams/forger_dqn_fixed.yml -f logs-fixed
# (`-f` keeps these runs apart from ForgER's, which also go to <log folder>/forger_dqn/; another share, e.g. 0.1:
# -params "demo_ratio:'constant(0.1)'".) Every entry mirrors zoo_hyperparams/forger_dqn.yml except `demo_ratio`.
# `demonstrations` names a dataset of sb3_forger.datasets (recorded on first use into $SB3_FORGER_DATA or
# ~/.cache/sb3_forger/demonstrations) or a path.

CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  demonstrations: cartpole-high
  pretrain_steps: 2000
  demo_ratio: "constant(0.5)"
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
  demo_ratio: "constant(0.5)"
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
  demo_ratio: "constant(0.5)"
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
  demo_ratio: "constant(0.5)"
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
  demo_ratio: "constant(0.5)"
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
  demo_ratio: "constant(0.5)"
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
