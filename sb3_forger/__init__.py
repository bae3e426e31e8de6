"""sb3-forger: Forgetful Experience Replay (ForgER) for Stable-Baselines3."""

import os
from typing import Any

from sb3_forger.dqn import ForgERDQN
from sb3_forger.forger.schedules import (
    ConstantRatio,
    DemoRatioSchedule,
    ExponentialForgetting,
    LinearForgetting,
    StepForgetting,
)
from sb3_forger.qrdqn import ForgERQRDQN
from sb3_forger.registration import GYM_IDS, register_envs

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

register_envs()


def __getattr__(name: str) -> Any:
    # the hierarchy is imported on first use, so that importing a learner never loads it (see tests/test_layering.py)
    if name == "HierarchicalForgER":
        from sb3_forger.hierarchy import HierarchicalForgER

        return HierarchicalForgER
    raise AttributeError(f"module 'sb3_forger' has no attribute {name!r}")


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
