"""The Crafter benchmark's methods, experiments, items and fixed settings."""

import os
from typing import Dict, Optional, Tuple

from sb3_forger.hierarchy.survival import SurvivalOption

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
"""The env of the Crafter benchmark's training, evaluation and demonstrations (pixels, the ObtainDiamond reward)."""

# ----------------------------------------------------------------------------------------------------------------
# The protocol experiment: crafter's own evaluation protocol (Hafner 2021), on the symbolic observation
# ----------------------------------------------------------------------------------------------------------------

PROTOCOL_ENV_ID = "sb3_forger/CrafterSymbolic-v0"
"""The protocol's training env: crafter's own reward, crafter's 10000-step limit, the symbolic observation."""
PROTOCOL_DEMO_ENV_ID = "sb3_forger/CrafterSymbolicObtainDiamond-v0"
"""Where the protocol's demonstrations are recorded: the benchmark's worlds and expert, with the symbolic observation."""
PROTOCOL_EVAL_ENV_ID = "sb3_forger/CrafterSymbolicObtainDiamond-v0"
"""The env of the protocol's evaluation table: the benchmark's table (:data:`ENV_ID`), with the symbolic observation."""

PROTOCOL_EXPERIMENT = "protocol"
"""The experiment name of the protocol's runs (``protocol/<method>/seed<k>``)."""

PROTOCOL_METHODS: Dict[str, str] = {
    "hier-survival": "HierarchicalForgER, extracted chain + survival options",
    "hier": "HierarchicalForgER, extracted chain",
    "forger": "ForgERDQN (flat)",
    "dqn": "DQN (flat, no demonstrations)",
    "ppo": "PPO (flat, no demonstrations)",
}
"""The protocol's methods, in the order they run, -> label."""

PROTOCOL_HIERARCHY_METHODS: Tuple[str, ...] = ("hier-survival", "hier")
"""The protocol's hierarchies (the others are flat agents)."""

PROTOCOL_DEMO_METHODS: Tuple[str, ...] = ("hier-survival", "hier", "forger")
"""The protocol's methods that learn from the demonstrations (the others never record them)."""

PROTOCOL_SEEDS: Tuple[int, ...] = (0, 1, 2)
"""The protocol's seeds."""

PROTOCOL_SURVIVAL: Tuple[SurvivalOption, ...] = (
    # health first: below 4 two zombie hits (2 each) or one hit while asleep (7) kill, so it outranks every need
    SurvivalOption(vital="health", below=4, until=7),
    # a sip gives 1 drink and thirst takes 1 every ~20 steps: 2 left is ~40 steps of margin; until 7 makes it drink 5 sips
    SurvivalOption(vital="drink", below=3, until=7),
    # a cow gives 6 food (a ripe plant 4) and hunger takes 1 every ~25 steps: one cow from 2 ends the option at 8
    SurvivalOption(vital="food", below=3, until=6),
    # crafter keeps a sleeper asleep until energy is full (9): until 9 keeps the whole sleep inside the option
    SurvivalOption(vital="energy", below=3, until=9),
)
"""The survival options of ``hier-survival`` (:meth:`~sb3_forger.hierarchy.SubgoalChain.with_survival`), in priority
order. Crafter's vitals run 0..9 and start at 9; health drops by 1 every ~16 steps while food, drink or energy is at
0, and regenerates by 1 every ~26 steps (13 asleep) while none is; sleeping restores 1 energy every ~11 steps."""

CRAFTER_SCOREBOARD_SOURCE = "danijar/crafter README.md, commit 8e341bb8db9ee841b037cdb2cb1fbdb4a6efe090"
"""Where :data:`CRAFTER_SCOREBOARD` is copied from."""

CRAFTER_SCOREBOARD: Tuple[Tuple[str, str, float, float, Optional[float], Optional[float]], ...] = (
    # (category, algorithm, score %, its std over seeds, reward, its std): None where the README has "-"
    ("reinforcement learning", "Curious Replay", 19.4, 1.6, None, None),
    ("reinforcement learning", "PPO (ResNet)", 15.6, 1.6, 10.3, 0.5),
    ("reinforcement learning", "DreamerV3", 14.5, 1.6, 11.7, 1.9),
    ("reinforcement learning", "LSTM-SPCNN", 12.1, 0.8, None, None),
    ("reinforcement learning", "EDE", 11.7, 1.0, None, None),
    ("reinforcement learning", "OC-SA", 11.1, 0.7, None, None),
    ("reinforcement learning", "DreamerV2", 10.0, 1.2, 9.0, 1.7),
    ("reinforcement learning", "PPO", 4.6, 0.3, 4.2, 1.2),
    ("reinforcement learning", "Rainbow", 4.3, 0.2, 6.0, 1.3),
    ("unsupervised", "Plan2Explore", 2.1, 0.1, 2.1, 1.5),
    ("unsupervised", "RND", 2.0, 0.1, 0.7, 1.3),
    ("unsupervised", "Random", 1.6, 0.0, 2.1, 1.3),
    ("external knowledge", "Human", 50.5, 6.8, 14.3, 2.3),
    ("external knowledge", "SPRING", 27.3, 1.2, 12.3, 0.7),
    ("external knowledge", "Achievement Distillation", 21.8, 1.4, 12.6, 0.3),
)
"""Crafter's published scoreboard (pixels, 1M environment steps; the external-knowledge rows are defined more broadly),
for reference next to the protocol's results: its ``PPO`` row is Stable-Baselines3's PPO with its defaults."""
