"""Hierarchical ForgER: subgoal chains extracted from demonstrations, each subgoal's demonstrations, and
:class:`HierarchicalForgER`, one Stable-Baselines3 model per subgoal routed by inventory."""

from sb3_forger.hierarchy.hierarchical_forger import HierarchicalForgER
from sb3_forger.hierarchy.subgoals import (
    CHAIN_FORMAT,
    CRAFTER_ACTIONS,
    CRAFTER_CRAFT_ACTIONS,
    CRAFTER_ITEMS,
    CRAFTER_VITALS,
    GainEvent,
    Subgoal,
    SubgoalChain,
    SubgoalGraph,
    SubgoalRun,
    build_subgoal_graph,
    collected_counts,
    decrease_penalties,
    decrease_weights,
    extract_chain,
    gain_events,
    inventories,
    slice_demonstrations,
    trajectory_subgoals,
)

__all__ = [
    "CHAIN_FORMAT",
    "CRAFTER_ACTIONS",
    "CRAFTER_CRAFT_ACTIONS",
    "CRAFTER_ITEMS",
    "CRAFTER_VITALS",
    "GainEvent",
    "HierarchicalForgER",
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
    "trajectory_subgoals",
]
