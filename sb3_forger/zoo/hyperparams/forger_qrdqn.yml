# ForgERQRDQN (ForgER on sb3-contrib's QR-DQN) hyperparameters, in the RL Baselines3 Zoo format:
#   python -m sb3_forger.zoo.train --algo forger_qrdqn --env LunarLander-v2
# The ForgER settings are those of forger_dqn.yml for the same environment; the number of quantiles is rl-zoo3's
# tuned QR-DQN value (qrdqn.yml). `demonstrations` names a dataset of sb3_forger.datasets (recorded on first use) or
# a path. benchmarks/ builds its ForgERQRDQN agents from these entries.

CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  demonstrations: cartpole-high
  pretrain_steps: 2000
  demo_ratio: "linear(30)"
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
  policy_kwargs: "dict(net_arch=[256, 256], n_quantiles=10)"

LunarLander-v2:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  demonstrations: lunarlander-high
  pretrain_steps: 5000
  demo_ratio: "linear(50)"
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
  policy_kwargs: "dict(net_arch=[256, 256], n_quantiles=170)"
