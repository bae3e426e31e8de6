"""
Subgoal chains from demonstrations (the hierarchical ForgER of Skrynnik et al. 2020, section 4.3), gathered in one
place: inventory tables (:mod:`~sb3_forger.hierarchy.inventories`), the chain and its file
(:mod:`~sb3_forger.hierarchy.chain`), extracting it (:mod:`~sb3_forger.hierarchy.extraction`) and each model's
segments (:mod:`~sb3_forger.hierarchy.slicing`). The rules are listed in ``docs/hierarchy.md``.
"""

# the modules that hold these names; importing them from here keeps working
from sb3_forger.hierarchy.chain import CHAIN_FORMAT, Subgoal, SubgoalChain
from sb3_forger.hierarchy.extraction import (
    GainEvent,
    SubgoalGraph,
    SubgoalRun,
    build_subgoal_graph,
    extract_chain,
    gain_events,
    trajectory_subgoals,
)
from sb3_forger.hierarchy.inventories import collected_counts, decrease_penalties, decrease_weights, inventories
from sb3_forger.hierarchy.slicing import slice_demonstrations, slice_survival_demonstrations

__all__ = [
    "CHAIN_FORMAT",
    "GainEvent",
    "Subgoal",
    "SubgoalChain",
    "SubgoalGraph",
    "SubgoalRun",
    "build_subgoal_graph",
    "collected_counts",
    "decrease_penalties",
    "decrease_weights",
    "extract_chain",
    "gain_events",
    "inventories",
    "slice_demonstrations",
    "slice_survival_demonstrations",
    "trajectory_subgoals",
]
