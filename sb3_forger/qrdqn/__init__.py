"""ForgERQRDQN: ForgER on sb3-contrib's QR-DQN (quantile regression), with sb3-contrib's quantile-network policies."""

from sb3_forger.qrdqn.forger_qrdqn import ForgERQRDQN
from sb3_forger.qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QRDQNPolicy, QuantileNetwork

__all__ = ["CnnPolicy", "ForgERQRDQN", "MlpPolicy", "MultiInputPolicy", "QRDQNPolicy", "QuantileNetwork"]
