"""
The ForgER parts any off-policy learner reuses: the prioritized buffers (a sum tree, a transition store with n-step
returns, and the demonstration/agent pair sampled by the forgetting schedule), the forgetting schedules, and the
loss terms. The learners built from them live in :mod:`sb3_forger.dqn` and :mod:`sb3_forger.qrdqn`.
"""

from sb3_forger.forger.replay_buffer import ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.forger.schedules import (
    ConstantRatio,
    DemoRatioSchedule,
    ExponentialForgetting,
    LinearForgetting,
    StepForgetting,
    parse_demo_ratio,
)
from sb3_forger.forger.sum_tree import SumTree
from sb3_forger.forger.transition_store import PrioritizedTransitionStore, TransitionBatch

__all__ = [
    "ConstantRatio",
    "DemoRatioSchedule",
    "ExponentialForgetting",
    "ForgERReplayBuffer",
    "ForgERReplaySamples",
    "LinearForgetting",
    "PrioritizedTransitionStore",
    "StepForgetting",
    "SumTree",
    "TransitionBatch",
    "parse_demo_ratio",
]
