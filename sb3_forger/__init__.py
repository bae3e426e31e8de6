"""sb3-forger: Forgetful Experience Replay (ForgER) for Stable-Baselines3."""

import os

import sb3_forger.envs  # noqa: F401  (registers the sb3_forger/... gymnasium ids)
from sb3_forger.dqn import ForgERDQN
from sb3_forger.forger.schedules import (
    ConstantRatio,
    DemoRatioSchedule,
    ExponentialForgetting,
    LinearForgetting,
    StepForgetting,
)
from sb3_forger.qrdqn import ForgERQRDQN

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "ConstantRatio",
    "DemoRatioSchedule",
    "ExponentialForgetting",
    "ForgERDQN",
    "ForgERQRDQN",
    "LinearForgetting",
    "StepForgetting",
    "__version__",
]
