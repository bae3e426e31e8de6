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

Experiment ``protocol`` is crafter's own evaluation protocol (``benchmarks/crafter_protocol.py``, see
:mod:`harness.crafter.protocol`): every method of :data:`PROTOCOL_METHODS` trains for 1M env steps on the symbolic
``sb3_forger/CrafterSymbolic-v0`` with crafter's reward, and is scored on all its training episodes (the success rates
of the 22 achievements and the Crafter score), then on the evaluation pool as above.

The scripted demonstrator's own per-item success is measured by :func:`evaluate_crafter_expert`
(``benchmarks/crafter_expert.py``).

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
    PROTOCOL_METHODS,
    PROTOCOL_SEEDS,
    PROTOCOL_SURVIVAL,
)
from harness.crafter.demonstrations import crafter_rewards, ensure_crafter_demonstrations, with_crafter_rewards
from harness.crafter.evaluation import epsilon_greedy, greedy_agreement, model_actor
from harness.crafter.expert_evaluation import evaluate_crafter_expert
from harness.crafter.network import CrafterExtractor
from harness.crafter.protocol import execute_protocol_run, protocol_executor
from harness.crafter.protocol_aggregation import aggregate_protocol, load_protocol_records, protocol_markdown
from harness.crafter.protocol_settings import (
    PROTOCOL_SMOKE_SETTINGS,
    PROTOCOL_STANDARD_SETTINGS,
    ProtocolRunSpec,
    ProtocolSettings,
    partial_stats_path,
    protocol_runs,
)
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
from harness.crafter.training_episodes import TrainingEpisodeRecorder, success_rates, training_summary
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
    "PROTOCOL_METHODS",
    "PROTOCOL_SEEDS",
    "PROTOCOL_SMOKE_SETTINGS",
    "PROTOCOL_STANDARD_SETTINGS",
    "PROTOCOL_SURVIVAL",
    "SMOKE_SETTINGS",
    "STANDARD_SETTINGS",
    "CrafterExtractor",
    "CrafterRunSpec",
    "CrafterSettings",
    "ProtocolRunSpec",
    "ProtocolSettings",
    "TrainingEpisodeRecorder",
    "aggregate_crafter",
    "aggregate_protocol",
    "build_hierarchy",
    "clipped_reward",
    "count_items",
    "crafter_rewards",
    "crafter_runs",
    "crafter_score",
    "death_cause",
    "ensure_crafter_demonstrations",
    "epsilon_greedy",
    "evaluate_crafter_expert",
    "evaluate_policy_on_pool",
    "execute_crafter_run",
    "execute_protocol_run",
    "extract_kwargs",
    "fight_fragments",
    "flat_demonstrations",
    "forger_kwargs",
    "greedy_agreement",
    "load_crafter_records",
    "load_protocol_records",
    "missing_runs",
    "model_actor",
    "partial_stats_path",
    "protocol_executor",
    "protocol_markdown",
    "protocol_runs",
    "stone_chain",
    "success_rates",
    "summarize_episodes",
    "training_summary",
    "two_proportion_z",
    "with_crafter_rewards",
]
