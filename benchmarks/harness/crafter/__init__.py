"""
The Crafter evaluation of :class:`~sb3_forger.hierarchy.HierarchicalForgER`: the paper's ObtainDiamond comparison
(Skrynnik et al. 2020: per item, the share of episodes that obtained it) on ``sb3_forger/CrafterObtainDiamond-v0``.

Experiment ``main`` trains every method for the same number of environment steps and evaluates it on one fixed pool of
evaluation worlds (``reset(seed=s)`` for ``s`` in :attr:`CrafterSettings.eval_seeds`), counting the episodes in which
each item of :data:`~sb3_forger.experts.crafter.TECH_TREE` was obtained:

- ``hier-extract``: :class:`~sb3_forger.hierarchy.HierarchicalForgER` with the chain extracted from the
  demonstrations by :func:`~sb3_forger.hierarchy.extract_chain` (with :func:`extract_kwargs`);
- ``hier-edited``: the same with a hand-edited chain (the paper's ForgER++), ``benchmarks/crafter_chain_edited.json``;
- ``hier-extract-health``: ``hier-extract`` whose subgoal models also lose :data:`HEALTH_PENALTY` of pseudo-reward per
  health point lost (``decrease_penalty``), since nothing in the item rewards teaches them to survive;
- ``hier-extract-fights``: ``hier-extract`` whose subgoal models all imitate the demonstrator's fights, the
  :func:`fight_fragments` of the demonstrations given as ``shared_demonstrations``;
- ``forger``: one flat :class:`~sb3_forger.ForgERDQN` on the environment's reward, with the same demonstrations;
- ``dqn``: Stable-Baselines3's DQN from scratch, same network and budget;
- ``demonstrator``: the noisy expert that recorded the demonstrations (not trained);
- ``random``: uniformly random actions (not trained), the floor a learned agent has to clear.

Experiment ``ablation`` is the task-specific augmentation ablation on the stone subgoal: a hierarchy whose chain is
the edited chain up to its first ``stone`` subgoal, with ``augmentation`` on and off, over several seeds; it counts the
evaluation episodes that obtained stone.

Runs go through :func:`harness.runner.run_grid` (one JSON file per finished run, written atomically, a
repeated command skips finished runs). The demonstrations are recorded once, on first use, into the data folder.
"""

from harness.crafter.aggregation import DEEP_ITEMS, aggregate_crafter, missing_runs, two_proportion_z
from harness.crafter.constants import (
    ABLATION_ITEM,
    CRAFTER_ACHIEVEMENTS,
    CRAFTER_EXPERIMENTS,
    CRAFTER_METHODS,
    EDITED_CHAIN_PATH,
    ENV_ID,
    EVALUATION_ONLY,
    FIGHT_ACHIEVEMENTS,
    FIGHT_WINDOW,
    FLAT_METHODS,
    HEALTH_PENALTY,
    HIERARCHICAL_METHODS,
    ITEM_LABELS,
)
from harness.crafter.demonstrations import ensure_crafter_demonstrations
from harness.crafter.evaluation import epsilon_greedy, greedy_agreement, model_actor
from harness.crafter.network import CrafterExtractor
from harness.crafter.scores import count_items, crafter_score, summarize_episodes
from harness.crafter.settings import SMOKE_SETTINGS, STANDARD_SETTINGS, CrafterRunSpec, CrafterSettings, crafter_runs
from harness.crafter.training import (
    build_hierarchy,
    clipped_reward,
    execute_crafter_run,
    extract_kwargs,
    fight_fragments,
    flat_demonstrations,
    forger_kwargs,
    load_crafter_records,
    stone_chain,
)
from sb3_forger.envs.crafter_episodes import death_cause, evaluate_policy_on_pool

__all__ = [
    "ABLATION_ITEM",
    "CRAFTER_ACHIEVEMENTS",
    "CRAFTER_EXPERIMENTS",
    "CRAFTER_METHODS",
    "DEEP_ITEMS",
    "EDITED_CHAIN_PATH",
    "ENV_ID",
    "EVALUATION_ONLY",
    "FIGHT_ACHIEVEMENTS",
    "FIGHT_WINDOW",
    "FLAT_METHODS",
    "HEALTH_PENALTY",
    "HIERARCHICAL_METHODS",
    "ITEM_LABELS",
    "SMOKE_SETTINGS",
    "STANDARD_SETTINGS",
    "CrafterExtractor",
    "CrafterRunSpec",
    "CrafterSettings",
    "aggregate_crafter",
    "build_hierarchy",
    "clipped_reward",
    "count_items",
    "crafter_runs",
    "crafter_score",
    "death_cause",
    "ensure_crafter_demonstrations",
    "epsilon_greedy",
    "evaluate_policy_on_pool",
    "execute_crafter_run",
    "extract_kwargs",
    "fight_fragments",
    "flat_demonstrations",
    "forger_kwargs",
    "greedy_agreement",
    "load_crafter_records",
    "missing_runs",
    "model_actor",
    "stone_chain",
    "summarize_episodes",
    "two_proportion_z",
]
