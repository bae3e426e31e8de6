"""The Crafter benchmark's methods, experiments, items and fixed settings."""

import os
from typing import Dict, Tuple

CRAFTER_ACHIEVEMENTS: Tuple[str, ...] = (
    "collect_coal",
    "collect_diamond",
    "collect_drink",
    "collect_iron",
    "collect_sapling",
    "collect_stone",
    "collect_wood",
    "defeat_skeleton",
    "defeat_zombie",
    "eat_cow",
    "eat_plant",
    "make_iron_pickaxe",
    "make_iron_sword",
    "make_stone_pickaxe",
    "make_stone_sword",
    "make_wood_pickaxe",
    "make_wood_sword",
    "place_furnace",
    "place_plant",
    "place_stone",
    "place_table",
    "wake_up",
)
"""Crafter 1.8.3's 22 achievements (``crafter.constants.achievements``), over which the Crafter score is taken."""

ITEM_LABELS: Dict[str, str] = {
    "collect_wood": "wood",
    "place_table": "table",
    "make_wood_pickaxe": "wood pickaxe",
    "collect_stone": "stone",
    "collect_coal": "coal",
    "make_stone_pickaxe": "stone pickaxe",
    "place_furnace": "furnace",
    "collect_iron": "iron",
    "make_iron_pickaxe": "iron pickaxe",
    "collect_diamond": "diamond",
}
"""Achievement of :data:`~sb3_forger.experts.crafter.TECH_TREE` -> the item name of the table."""

ABLATION_ITEM = "collect_stone"
"""The achievement the augmentation ablation counts."""

CRAFTER_METHODS: Dict[str, str] = {
    "hier-extract": "HierarchicalForgER, extracted chain",
    "hier-edited": "HierarchicalForgER, hand-edited chain (ForgER++)",
    "hier-extract-health": "HierarchicalForgER, extracted chain, health-loss penalty",
    "hier-extract-fights": "HierarchicalForgER, extracted chain, every subgoal imitates the fights",
    "forger": "ForgERDQN (flat)",
    "dqn": "DQN (flat, no demonstrations)",
    "demonstrator": "Demonstrator (noisy expert)",
    "random": "Uniformly random actions",
    "stone-aug-on": "stone subgoal, augmentation on",
    "stone-aug-off": "stone subgoal, augmentation off",
}
"""Method name -> label, for the runs and the report."""

HEALTH_PENALTY = 0.1
"""Pseudo-reward the subgoal models of ``hier-extract-health`` lose per health point lost (a zombie's hit costs 0.2,
against +1 for the subgoal's item): the ``decrease_penalty={"health": HEALTH_PENALTY}`` of the hierarchy."""

FIGHT_WINDOW = 8
"""Steps of a :func:`fight_fragments` fragment, up to and including the hit that defeats the creature: a zombie has 5
health and a hit takes 1 (2 with a wood sword, 3 with a stone one), and the player has to face it first."""

FIGHT_ACHIEVEMENTS: Tuple[str, ...] = ("defeat_zombie", "defeat_skeleton")
"""The achievements that count a won fight."""

CRAFTER_EXPERIMENTS: Dict[str, Tuple[str, ...]] = {
    # in order of importance: hierarchy against both flat agents first, then ForgER++, the evaluation-only rows
    "main": (
        "hier-extract",
        "forger",
        "dqn",
        "hier-edited",
        "hier-extract-health",
        "hier-extract-fights",
        "demonstrator",
        "random",
    ),
    "ablation": ("stone-aug-on", "stone-aug-off"),
}
"""Experiment -> its methods, in the order they run."""

EVALUATION_ONLY: Tuple[str, ...] = ("demonstrator", "random")
"""Methods that are not trained: one evaluation on the pool, on the first seed asked for, is the whole row."""

HIERARCHICAL_METHODS: Tuple[str, ...] = ("hier-extract", "hier-edited", "hier-extract-health", "hier-extract-fights")
"""The hierarchies of ``main``, each compared with every flat agent on the deep items."""
FLAT_METHODS: Tuple[str, ...] = ("forger", "dqn")
"""The flat agents of ``main``."""

# benchmarks/harness/crafter/constants.py -> benchmarks/crafter_chain_edited.json
EDITED_CHAIN_PATH = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "crafter_chain_edited.json"
)
"""The hand-edited chain (ForgER++) of the ``hier-edited`` method and the ablation."""

ENV_ID = "sb3_forger/CrafterObtainDiamond-v0"
