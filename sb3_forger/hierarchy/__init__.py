"""Hierarchical ForgER: subgoal chains extracted from demonstrations, each subgoal's demonstrations, survival options
that take control while a vital statistic is low, and :class:`HierarchicalForgER`, one Stable-Baselines3 model per
subgoal and per option, routed by inventory. All of it is generic: Crafter's items, vitals and craft actions are in
:mod:`sb3_forger.hierarchy.crafter`."""

from sb3_forger.hierarchy.hierarchical_forger import HierarchicalForgER
from sb3_forger.hierarchy.subgoals import (
    CHAIN_FORMAT,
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
    slice_survival_demonstrations,
    trajectory_subgoals,
)
from sb3_forger.hierarchy.survival import SurvivalOption, survival_route

__all__ = [
    "CHAIN_FORMAT",
    "GainEvent",
    "HierarchicalForgER",
    "Subgoal",
    "SubgoalChain",
    "SubgoalGraph",
    "SubgoalRun",
    "SurvivalOption",
    "build_subgoal_graph",
    "collected_counts",
    "decrease_penalties",
    "decrease_weights",
    "extract_chain",
    "gain_events",
    "inventories",
    "slice_demonstrations",
    "slice_survival_demonstrations",
    "survival_route",
    "trajectory_subgoals",
]
