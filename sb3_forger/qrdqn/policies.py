"""
The policies of :class:`~sb3_forger.qrdqn.ForgERQRDQN`: sb3-contrib's QR-DQN policies as they are (ForgER needs
nothing beyond a quantile network and its target), named here so that this folder mirrors :mod:`sb3_forger.dqn`.
"""

from sb3_contrib.qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QRDQNPolicy, QuantileNetwork

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "QRDQNPolicy", "QuantileNetwork"]
