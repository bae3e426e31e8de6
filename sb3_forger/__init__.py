"""sb3-forger: Forgetful Experience Replay (ForgER) for Stable-Baselines3."""

import os

from sb3_forger.dqn import ForgERDQN
from sb3_forger.forger.schedules import (
    ConstantRatio,
    DemoRatioSchedule,
    ExponentialForgetting,
    LinearForgetting,
    StepForgetting,
)
from sb3_forger.hierarchy import HierarchicalForgER
from sb3_forger.qrdqn import ForgERQRDQN
from sb3_forger.registration import GYM_IDS, register_envs

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

register_envs()

__all__ = [
    "GYM_IDS",
    "ConstantRatio",
    "DemoRatioSchedule",
    "ExponentialForgetting",
    "ForgERDQN",
    "ForgERQRDQN",
    "HierarchicalForgER",
    "LinearForgetting",
    "StepForgetting",
    "__version__",
    "register_envs",
]
