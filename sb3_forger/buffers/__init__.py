from sb3_forger.buffers.forger_buffer import ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.buffers.sum_tree import SumTree
from sb3_forger.buffers.transition_store import PrioritizedTransitionStore, TransitionBatch

__all__ = ["ForgERReplayBuffer", "ForgERReplaySamples", "PrioritizedTransitionStore", "SumTree", "TransitionBatch"]
