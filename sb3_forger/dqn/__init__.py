"""ForgERDQN: ForgER on Stable-Baselines3's DQN, with its Q-network policies (dueling and noisy options)."""

from sb3_forger.dqn.forger_dqn import ForgERDQN
from sb3_forger.dqn.policies import CnnPolicy, ForgERPolicy, ForgERQNetwork, MlpPolicy, MultiInputPolicy, NoisyLinear

__all__ = ["CnnPolicy", "ForgERDQN", "ForgERPolicy", "ForgERQNetwork", "MlpPolicy", "MultiInputPolicy", "NoisyLinear"]
