"""ForgER: Forgetful Experience Replay for Stable-Baselines3."""

from sb3_forger.forger.forger_dqn import ForgERDQN
from sb3_forger.forger.policies import CnnPolicy, ForgERPolicy, ForgERQNetwork, MlpPolicy, MultiInputPolicy, NoisyLinear

__all__ = ["CnnPolicy", "ForgERDQN", "ForgERPolicy", "ForgERQNetwork", "MlpPolicy", "MultiInputPolicy", "NoisyLinear"]
