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

import dataclasses
import json
import os
import time
import warnings
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, SupportsFloat, Tuple, Union, overload

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from harness.runner import RUN_FORMAT
from sb3_forger.common.json_utils import library_versions, to_jsonable
from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES
from sb3_forger.envs.crafter_episodes import death_cause, evaluate_policy_on_pool
from sb3_forger.experts.crafter import TECH_TREE

__all__ = [
    "ABLATION_ITEM",
    "CRAFTER_ACHIEVEMENTS",
    "CRAFTER_EXPERIMENTS",
    "CRAFTER_METHODS",
    "DEEP_ITEMS",
    "EDITED_CHAIN_PATH",
    "EVALUATION_ONLY",
    "FIGHT_ACHIEVEMENTS",
    "FIGHT_WINDOW",
    "HEALTH_PENALTY",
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

EDITED_CHAIN_PATH = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "benchmarks", "crafter_chain_edited.json"
)
"""The hand-edited chain (ForgER++) of the ``hier-edited`` method and the ablation."""

ENV_ID = "sb3_forger/CrafterObtainDiamond-v0"


# ----------------------------------------------------------------------------------------------------------------
# Scores and counts
# ----------------------------------------------------------------------------------------------------------------


def crafter_score(success_rates: Mapping[str, float]) -> float:
    """
    Crafter's score (Hafner 2021, section 3): ``S = exp(mean_i ln(1 + s_i)) - 1``, where ``s_i`` is the success rate
    **in percent** of each of the 22 achievements (the share of episodes that unlocked it at least once).

    :param success_rates: Achievement -> success rate in percent, for exactly :data:`CRAFTER_ACHIEVEMENTS`.
    :return: The score, in percent (0 when nothing is ever unlocked, 100 when everything always is).
    """
    names = set(success_rates)
    missing, unknown = sorted(set(CRAFTER_ACHIEVEMENTS) - names), sorted(names - set(CRAFTER_ACHIEVEMENTS))
    if missing or unknown:
        raise ValueError(
            f"crafter_score needs a success rate for each of crafter's 22 achievements: missing {missing}, unknown "
            f"{unknown} (pass a rate of 0 for achievements never unlocked)"
        )
    rates = np.array([float(success_rates[name]) for name in CRAFTER_ACHIEVEMENTS])
    if np.any(~np.isfinite(rates)) or np.any(rates < 0) or np.any(rates > 100):
        raise ValueError(f"success rates must be percentages in [0, 100], got {dict(zip(CRAFTER_ACHIEVEMENTS, rates))}")
    return float(np.exp(np.mean(np.log1p(rates))) - 1.0)


def count_items(episodes: Sequence[Mapping[str, Any]], achievements: Sequence[str] = TECH_TREE) -> Dict[str, int]:
    """
    In how many episodes each achievement was unlocked (count > 0 at the episode's end).

    :param episodes: Episode records, each with ``"achievements"``: achievement -> count (crafter's
        ``info["achievements"]`` at the last step). An achievement missing from a record counts 0.
    :param achievements: The achievements to count (default: the tech tree).
    :return: Achievement -> number of episodes.
    """
    counts = dict.fromkeys(achievements, 0)
    for i, episode in enumerate(episodes):
        if "achievements" not in episode:
            raise ValueError(f"episode record {i} has no 'achievements' entry: record info['achievements'] at its end")
        for name in achievements:
            counts[name] += int(episode["achievements"].get(name, 0) > 0)
    return counts


def summarize_episodes(episodes: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    The evaluation summary of a run: per-item counts, the success rates of all 22 achievements and the Crafter score.

    :param episodes: Episode records (see :func:`evaluate_policy_on_pool`).
    :return: ``n_episodes``, ``success`` (tech tree achievement -> episodes), ``achievement_rates`` (achievement ->
        percent), ``crafter_score``, ``return_mean``, ``length_mean``, ``deaths``, and, when the episodes recorded
        them, ``death_causes`` (cause -> deaths) and ``health_lost_mean`` (cause -> health points lost per episode).
    """
    n = len(episodes)
    if n == 0:
        raise ValueError("no evaluation episodes to summarize")
    all_counts = count_items(episodes, CRAFTER_ACHIEVEMENTS)
    rates = {name: 100.0 * count / n for name, count in all_counts.items()}
    summary: Dict[str, Any] = {
        "n_episodes": n,
        "success": count_items(episodes, TECH_TREE),
        "achievement_rates": rates,
        "crafter_score": crafter_score(rates),
        "return_mean": float(np.mean([e["return"] for e in episodes])),
        "length_mean": float(np.mean([e["length"] for e in episodes])),
        "deaths": int(sum(bool(e["died"]) for e in episodes)),
    }
    if all("health_lost" in e for e in episodes):  # run files from before the env reported causes have none
        causes = [e["death_cause"] for e in episodes if e["died"]]
        summary["death_causes"] = {cause: causes.count(cause) for cause in HEALTH_LOSS_CAUSES}
        summary["health_lost_mean"] = {
            cause: float(np.mean([e["health_lost"][cause] for e in episodes])) for cause in HEALTH_LOSS_CAUSES
        }
    return summary


# ----------------------------------------------------------------------------------------------------------------
# Network
# ----------------------------------------------------------------------------------------------------------------


class CrafterExtractor(BaseFeaturesExtractor):
    """
    A small features extractor for Crafter's ``Dict`` observation, cheap enough for CPU training: a two-layer CNN on
    ``pov`` (4x4 stride 4, then 3x3 stride 2: one cell of crafter's 9x9 view is about 7 pixels) and a linear layer on
    the inventory counts (scaled by 1/9, their maximum), concatenated.

    :param observation_space: The ``Dict`` space (``pov`` channel-first, as SB3 transposes it; ``inventory``).
    :param cnn_features: Output size of the image branch.
    :param inventory_features: Output size of the inventory branch.
    """

    def __init__(self, observation_space: spaces.Dict, cnn_features: int = 128, inventory_features: int = 32) -> None:
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {"pov", "inventory"}:
            raise ValueError(f"CrafterExtractor needs Crafter's Dict(pov, inventory) observation, got {observation_space}")
        pov = observation_space.spaces["pov"]
        inventory = observation_space.spaces["inventory"]
        assert pov.shape is not None and inventory.shape is not None
        super().__init__(observation_space, cnn_features + inventory_features)
        channels = pov.shape[0]
        self.cnn = th.nn.Sequential(
            th.nn.Conv2d(channels, 16, kernel_size=4, stride=4),
            th.nn.ReLU(),
            th.nn.Conv2d(16, 32, kernel_size=3, stride=2),
            th.nn.ReLU(),
            th.nn.Flatten(),
        )
        with th.no_grad():
            flat = self.cnn(th.zeros(1, *pov.shape)).shape[1]
        self.cnn_head = th.nn.Sequential(th.nn.Linear(flat, cnn_features), th.nn.ReLU())
        self.inventory_head = th.nn.Sequential(th.nn.Linear(inventory.shape[0], inventory_features), th.nn.ReLU())

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        image = self.cnn_head(self.cnn(observations["pov"]))  # SB3 scales images to [0, 1]
        inventory = self.inventory_head(observations["inventory"] / 9.0)
        return th.cat([image, inventory], dim=1)


# ----------------------------------------------------------------------------------------------------------------
# Settings and runs
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CrafterSettings:
    """
    Everything that fixes the results of the Crafter runs (stored in every run's file).

    :param budget: Environment steps of training of each method of ``main``.
    :param train_max_steps: Time limit of the training episodes.
    :param eval_first_seed: The first world seed of the evaluation pool.
    :param eval_episodes: Size of the evaluation pool (worlds ``eval_first_seed + i``).
    :param eval_max_steps: Time limit of the evaluation episodes.
    :param eval_epsilon: Share of random actions of the learned agents at evaluation (greedy otherwise).
    :param n_demos: Number of demonstration episodes.
    :param demo_first_seed: The world seed of the first demonstration (the next ones follow the env's stream).
    :param demo_noise: Epsilon of the noisy expert that records the demonstrations (and of the demonstrator row).
    :param demo_max_steps: Time limit of the demonstration episodes.
    :param pretrain_steps: Imitating-phase steps of the flat ForgERDQN.
    :param subgoal_pretrain_steps: Imitating-phase steps of each subgoal model of a hierarchy.
    :param demo_ratio_episodes: ForgER's forgetting: the demonstration share falls linearly to ``demo_ratio_floor`` at
        this episode (of the flat model; of each subgoal model, counting its sub-episodes).
    :param demo_ratio_floor: The share of demonstrations in each batch after ``demo_ratio_episodes``: 0 (the paper's
        forgetting) or more, so that the models never drop the demonstrations entirely.
    :param buffer_size: Replay buffer size of each model.
    :param learning_starts: Steps of each model before it trains.
    :param batch_size: Batch size.
    :param learning_rate: Adam learning rate.
    :param target_update_interval: Steps between target network updates (of each model).
    :param ablation_budget: Environment steps of training of each ablation run.
    :param ablation_eval_episodes: The ablation is evaluated on the first this many worlds of the pool.
    :param ablation_eval_max_steps: Time limit of the ablation's evaluation episodes.
    :param clip_flat_reward: Whether the flat agents (``forger``, ``dqn``) learn from the sign of the ObtainDiamond
        reward (+1 for each new tech tree item, in the environment and in the demonstrations), as Atari agents learn
        from clipped scores. Its doubling values (up to 1024) give n-step targets in the hundreds, whose TD loss drowns
        the large-margin loss: the flat ForgERDQN then hardly imitates at all. The subgoal models have their
        pseudo-rewards (+1 per unit of their item) either way, and the evaluation counts items, not reward.
    """

    budget: int = 10_000
    train_max_steps: int = 1000
    eval_first_seed: int = 1_000_000
    eval_episodes: int = 100
    eval_max_steps: int = 1000
    eval_epsilon: float = 0.05
    n_demos: int = 100
    demo_first_seed: int = 10_000
    demo_noise: float = 0.1
    demo_max_steps: int = 1000
    pretrain_steps: int = 108_000  # the hand-edited hierarchy's total: 9 subgoals x subgoal_pretrain_steps
    subgoal_pretrain_steps: int = 12_000
    demo_ratio_episodes: int = 30
    demo_ratio_floor: float = 0.0
    buffer_size: int = 20_000
    learning_starts: int = 200
    batch_size: int = 32
    learning_rate: float = 2.5e-4
    target_update_interval: int = 500
    ablation_budget: int = 3000
    ablation_eval_episodes: int = 20
    ablation_eval_max_steps: int = 300
    clip_flat_reward: bool = True

    def __post_init__(self) -> None:
        may_be_zero = ("budget", "ablation_budget", "pretrain_steps", "subgoal_pretrain_steps", "learning_starts")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "clip_flat_reward":
                if not isinstance(value, bool):
                    raise ValueError(f"CrafterSettings.clip_flat_reward={value!r} must be True or False")
            elif field.name in ("eval_epsilon", "demo_noise", "demo_ratio_floor", "learning_rate"):
                if not 0.0 <= float(value) <= 1.0:
                    raise ValueError(f"CrafterSettings.{field.name}={value} must lie in [0, 1]")
            elif field.name in may_be_zero or field.name.endswith("_first_seed"):
                if int(value) < 0:
                    raise ValueError(f"CrafterSettings.{field.name}={value} must be >= 0")
            elif int(value) < 1:
                raise ValueError(f"CrafterSettings.{field.name}={value} must be >= 1")
        if self.ablation_eval_episodes > self.eval_episodes:
            raise ValueError(
                f"ablation_eval_episodes={self.ablation_eval_episodes} exceeds eval_episodes={self.eval_episodes}: the "
                "ablation uses the first worlds of the evaluation pool"
            )

    @property
    def eval_seeds(self) -> List[int]:
        """The world seeds of the evaluation pool."""
        return [self.eval_first_seed + i for i in range(self.eval_episodes)]

    def to_dict(self) -> Dict[str, Any]:
        """
        The settings as JSON types.

        ``demo_ratio_floor`` is left out at 0: run files written before it existed ran with that value, and their
        stored settings must keep matching the settings that would rerun them.
        """
        fields = dataclasses.asdict(self)
        if fields["demo_ratio_floor"] == 0.0:
            del fields["demo_ratio_floor"]
        return fields

    def with_assignments(self, assignments: Sequence[str]) -> "CrafterSettings":
        """
        These settings with some fields replaced, from ``name=value`` strings (the command line's ``--set``).

        :param assignments: For example ``["budget=200000", "buffer_size=100000", "clip_flat_reward=false"]``.
        :return: The new settings (validated like any other).
        """
        names = sorted(field.name for field in dataclasses.fields(self))
        kinds = {bool: "true or false", int: "an integer", float: "a number"}
        changes: Dict[str, Any] = {}
        for assignment in assignments:
            name, separator, text = (part.strip() for part in assignment.partition("="))
            if not separator or not name or not text:
                raise ValueError(f"setting {assignment!r}: write it as name=value, e.g. budget=200000")
            if name not in names:
                raise ValueError(f"unknown Crafter setting {name!r}: choose from {names}")
            kind = type(getattr(self, name))
            try:
                if kind is bool:
                    changes[name] = {"true": True, "false": False}[text.lower()]
                else:
                    changes[name] = kind(text)
            except (KeyError, ValueError):
                raise ValueError(f"setting {assignment!r}: {name} takes {kinds[kind]}, not {text!r}") from None
        return dataclasses.replace(self, **changes)


STANDARD_SETTINGS = CrafterSettings()
"""The settings of the committed results (``python benchmarks/crafter_hierarchy.py``)."""

SMOKE_SETTINGS = CrafterSettings(
    budget=120,
    train_max_steps=60,
    eval_episodes=2,
    eval_max_steps=40,
    n_demos=2,
    demo_max_steps=150,
    pretrain_steps=4,
    subgoal_pretrain_steps=2,
    demo_ratio_episodes=2,
    buffer_size=300,
    learning_starts=20,
    batch_size=4,
    target_update_interval=50,
    ablation_budget=40,
    ablation_eval_episodes=1,
    ablation_eval_max_steps=20,
)
"""A tiny budget that runs every method in a couple of minutes (tests, a first check of a set-up)."""


@dataclasses.dataclass(frozen=True)
class CrafterRunSpec:
    """
    One Crafter run, as :func:`harness.runner.run_grid` takes it (``run_id`` and ``to_dict``).

    :param grid: ``"crafter"`` or ``"crafter-smoke"``.
    :param experiment: ``"main"`` or ``"ablation"``.
    :param method: A key of :data:`CRAFTER_METHODS`.
    :param seed: The run's seed.
    :param settings: The settings.
    """

    grid: str
    experiment: str
    method: str
    seed: int
    settings: CrafterSettings

    def __post_init__(self) -> None:
        if self.experiment not in CRAFTER_EXPERIMENTS:
            raise ValueError(f"unknown Crafter experiment {self.experiment!r}: choose one of {sorted(CRAFTER_EXPERIMENTS)}")
        if self.method not in CRAFTER_EXPERIMENTS[self.experiment]:
            raise ValueError(
                f"method {self.method!r} is not part of experiment {self.experiment!r}: choose one of "
                f"{list(CRAFTER_EXPERIMENTS[self.experiment])}"
            )

    @property
    def run_id(self) -> str:
        """``<experiment>/<method>/seed<k>``."""
        return f"{self.experiment}/{self.method}/seed{self.seed}"

    def to_dict(self) -> Dict[str, Any]:
        """The spec as stored in the run's file."""
        return {
            "grid": self.grid,
            "experiment": self.experiment,
            "method": self.method,
            "seed": self.seed,
            "settings": self.settings.to_dict(),
        }


def crafter_runs(
    seeds: Sequence[int] = (0, 1),
    ablation_seeds: Sequence[int] = (0, 1, 2),
    experiments: Optional[Sequence[str]] = None,
    methods: Optional[Sequence[str]] = None,
    smoke: bool = False,
    settings: Optional[CrafterSettings] = None,
) -> List[CrafterRunSpec]:
    """
    The Crafter runs, in the order they should run: ``main`` seed by seed (methods by importance), then the ablation
    seed by seed (on, off alternating).

    :param seeds: Seeds of ``main``.
    :param ablation_seeds: Seeds of ``ablation``.
    :param experiments: Only these experiments (default both).
    :param methods: Only these methods.
    :param smoke: Use :data:`SMOKE_SETTINGS` (grid ``crafter-smoke``).
    :param settings: Settings (default :data:`STANDARD_SETTINGS`, or the smoke ones).
    :return: The runs.
    """
    unknown = sorted(set(experiments or ()) - set(CRAFTER_EXPERIMENTS))
    if unknown:
        raise ValueError(f"unknown Crafter experiments {unknown}: choose from {sorted(CRAFTER_EXPERIMENTS)}")
    unknown = sorted(set(methods or ()) - set(CRAFTER_METHODS))
    if unknown:
        raise ValueError(f"unknown Crafter methods {unknown}: choose from {list(CRAFTER_METHODS)}")
    for name, values in (("seeds", seeds), ("ablation_seeds", ablation_seeds)):
        if len(set(values)) != len(values) or any(int(s) < 0 for s in values):
            raise ValueError(f"{name}={list(values)}: give distinct non-negative seeds")
    chosen = settings or (SMOKE_SETTINGS if smoke else STANDARD_SETTINGS)
    grid = "crafter-smoke" if smoke else "crafter"
    specs = []
    for experiment, experiment_seeds in (("main", seeds), ("ablation", ablation_seeds)):
        if experiments is not None and experiment not in experiments:
            continue
        for seed in experiment_seeds:
            for method in CRAFTER_EXPERIMENTS[experiment]:
                if methods is not None and method not in methods:
                    continue
                if method in EVALUATION_ONLY and seed != experiment_seeds[0]:
                    continue
                specs.append(CrafterRunSpec(grid, experiment, method, int(seed), chosen))
    return specs


# ----------------------------------------------------------------------------------------------------------------
# Demonstrations
# ----------------------------------------------------------------------------------------------------------------


def _demo_file_name(settings: CrafterSettings) -> str:
    return (
        f"crafter-benchmark-eps{settings.demo_noise:g}-n{settings.n_demos}-seed{settings.demo_first_seed}"
        f"-T{settings.demo_max_steps}.npz"
    )


def _demonstrator(env: gym.Env, settings: CrafterSettings, seed: int) -> Any:
    from sb3_forger.experts.crafter import CrafterExpert
    from sb3_forger.experts.noise import NoisyExpert

    return NoisyExpert(CrafterExpert(env, seed=seed), env.action_space, mode="epsilon", level=settings.demo_noise, seed=seed)


def ensure_crafter_demonstrations(settings: CrafterSettings, data_dir: str, log: Callable[[str], None] = print) -> str:
    """
    The path of the demonstrations of ``settings``, recorded first if the file does not exist yet.

    ``n_demos`` episodes of :class:`~sb3_forger.experts.crafter.CrafterExpert` under
    :class:`~sb3_forger.experts.noise.NoisyExpert` epsilon noise (``demo_noise``), the first in the world of
    ``reset(seed=demo_first_seed)``, each cut at ``demo_max_steps``. The infos are kept with the inventory and the
    achievements only. The file name holds the settings, and it is written atomically, so a recording interrupted
    half-way leaves no file and a finished one is never recorded again.

    :param settings: The settings.
    :param data_dir: Folder of the file.
    :param log: Where a progress line goes.
    :return: The ``.npz`` path.
    """
    from sb3_forger.demonstrations import save_demonstrations_npz
    from sb3_forger.experts.rollouts import collect_episodes

    path = os.path.join(data_dir, _demo_file_name(settings))
    if os.path.isfile(path):
        return path
    os.makedirs(data_dir, exist_ok=True)
    start = time.time()
    env = gym.make(ENV_ID, max_episode_steps=settings.demo_max_steps)
    demonstrator = _demonstrator(env, settings, settings.demo_first_seed)
    episodes, final = [], []
    for i in range(settings.n_demos):
        demonstrator.start_episode()
        seed = settings.demo_first_seed + i
        episode = collect_episodes(env, demonstrator, 1, seed=seed)[0]
        episode.infos = [
            {
                "inventory": dict(info["inventory"]),
                "achievements": dict(info["achievements"]),
                **({"TimeLimit.truncated": info["TimeLimit.truncated"]} if "TimeLimit.truncated" in info else {}),
            }
            for info in episode.infos or []
        ]
        episodes.append(episode)
        final.append({"achievements": episode.infos[-1]["achievements"]})
    env.close()
    save_demonstrations_npz(episodes, path, include_infos=True)
    reached = count_items(final)
    log(f"recorded {len(episodes)} Crafter demonstrations in {time.time() - start:.0f} s -> {path}; items: {reached}")
    return path


# ----------------------------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------------------------


def epsilon_greedy(
    greedy: Callable[[Dict[str, np.ndarray], bool], int], epsilon: float, n_actions: int, seed: int
) -> Callable[[Dict[str, np.ndarray], bool], int]:
    """
    An actor that takes ``greedy``'s action, or with probability ``epsilon`` a uniformly random one (the evaluation
    protocol's exploration).

    :param greedy: ``greedy(obs, episode_start) -> action``; asked at every step, so a routing state stays up to date.
    :param epsilon: Probability of a random action.
    :param n_actions: Number of discrete actions.
    :param seed: Seed of the random draws.
    :return: ``act(obs, episode_start) -> action``.
    """
    rng = np.random.default_rng(seed)

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action = greedy(obs, episode_start)  # always asked, so a routing state stays up to date
        if epsilon > 0 and rng.random() < epsilon:
            return int(rng.integers(n_actions))
        return action

    return act


def model_actor(model: Any) -> Callable[[Dict[str, np.ndarray], bool], int]:
    """The greedy actor of an SB3 model: ``act(obs, episode_start)`` is ``model.predict(obs, deterministic=True)``."""

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action, _ = model.predict(obs, deterministic=True)
        return int(action)

    return act


def greedy_agreement(model: Any, episodes: Sequence[Any], chunk: int = 2048) -> float:
    """
    The share of the episodes' steps at which the model's greedy action is the recorded one.

    :param model: An SB3 DQN-family model with a Dict observation space.
    :param episodes: :class:`~sb3_forger.demonstrations.Episode` s (their images are matched to the model's layout).
    :param chunk: Observations per forward pass.
    :return: The share, in [0, 1].
    """
    from sb3_forger.demonstrations import match_image_layout

    episodes = match_image_layout(episodes, model.observation_space)
    keys = list(episodes[0].obs)
    observations = {key: np.concatenate([episode.obs[key][:-1] for episode in episodes]) for key in keys}
    actions = np.concatenate([episode.acts for episode in episodes])
    hits = 0
    for start in range(0, len(actions), chunk):
        part = {key: value[start : start + chunk] for key, value in observations.items()}
        with th.no_grad():
            q_values = model.policy.q_net(model.policy.obs_to_tensor(part)[0])
        hits += int((q_values.argmax(dim=1).cpu().numpy() == actions[start : start + chunk]).sum())
    return hits / len(actions)


def _hierarchy_actor(hierarchy: Any) -> Callable[[Dict[str, np.ndarray], bool], int]:
    state: List[Any] = [None]

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action, state[0] = hierarchy.predict(
            obs, state=None if episode_start else state[0], episode_start=np.array([episode_start]), deterministic=True
        )
        return int(action)

    return act


# ----------------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------------


def _policy_kwargs() -> Dict[str, Any]:
    return dict(features_extractor_class=CrafterExtractor, net_arch=[128])


def _shared_kwargs(settings: CrafterSettings) -> Dict[str, Any]:
    return dict(
        learning_rate=settings.learning_rate,
        buffer_size=settings.buffer_size,
        learning_starts=settings.learning_starts,
        batch_size=settings.batch_size,
        train_freq=4,
        gradient_steps=1,
        target_update_interval=settings.target_update_interval,
        policy_kwargs=_policy_kwargs(),
    )


def forger_kwargs(settings: CrafterSettings, pretrain_steps: int) -> Dict[str, Any]:
    """
    The ForgERDQN keyword arguments every ForgERDQN of the benchmark shares: the subgoal models and the flat agent.

    :param settings: The settings.
    :param pretrain_steps: Gradient steps of the imitating phase.
    :return: Keyword arguments of :class:`~sb3_forger.ForgERDQN` (without the env, policy and demonstrations).
    """
    return dict(
        _shared_kwargs(settings),
        pretrain_steps=pretrain_steps,
        demo_ratio=f"linear({settings.demo_ratio_episodes}, end={settings.demo_ratio_floor!r})",
        n_step=10,
        exploration_initial_eps=0.1,
        exploration_final_eps=0.01,
    )


def stone_chain(chain: Any) -> Any:
    """
    The ablation's chain: ``chain`` up to and including its first ``stone`` subgoal.

    :param chain: A :class:`~sb3_forger.hierarchy.SubgoalChain`.
    :return: The shortened chain.
    """
    from sb3_forger.hierarchy import SubgoalChain

    items = chain.items
    if "stone" not in items:
        raise ValueError(f"the chain {items} has no stone subgoal: the augmentation ablation needs one")
    end = items.index("stone") + 1
    return SubgoalChain(list(chain)[:end], action_names=chain.action_names)


def _train_env(settings: CrafterSettings) -> gym.Env:
    return gym.make(ENV_ID, max_episode_steps=settings.train_max_steps)


def _flat_env(settings: CrafterSettings) -> gym.Env:
    env = _train_env(settings)
    return gym.wrappers.TransformReward(env, clipped_reward) if settings.clip_flat_reward else env


@overload
def clipped_reward(reward: np.ndarray) -> np.ndarray: ...  # type: ignore[overload-overlap]  # an array is SupportsFloat too


@overload
def clipped_reward(reward: SupportsFloat) -> float: ...


def clipped_reward(reward: Union[SupportsFloat, np.ndarray]) -> Union[float, np.ndarray]:
    """
    The sign of a reward, or of each reward of an array: what the flat agents learn from with
    :attr:`CrafterSettings.clip_flat_reward`, in the env and in the demonstrations alike.

    :param reward: One reward (the env wrapper's case) or an array of them (a demonstration's rewards).
    :return: A float for one reward, a float32 array of the same shape for an array.
    """
    if isinstance(reward, np.ndarray):
        return np.sign(reward).astype(np.float32)
    return float(np.sign(float(reward)))


def flat_demonstrations(demos: str, settings: CrafterSettings) -> Any:
    """
    The flat agents' demonstrations.

    :param demos: Path of the demonstration file.
    :param settings: The settings.
    :return: ``demos`` itself, or with :attr:`CrafterSettings.clip_flat_reward` its episodes with
        :func:`clipped_reward` applied to their rewards.
    """
    if not settings.clip_flat_reward:
        return demos
    from sb3_forger.demonstrations import load_demonstrations

    episodes = load_demonstrations(demos)
    for episode in episodes:
        episode.rews = clipped_reward(episode.rews)
    return episodes


def extract_kwargs(settings: CrafterSettings) -> Dict[str, Any]:
    """
    The ``extract_kwargs`` of the ``hier-extract`` method: Crafter's craft/place actions, and only the subgoals that
    at least half of the demonstrations hold (``min_trajectories``), which drops the one-off detours of the noise.

    :param settings: The settings.
    :return: Keyword arguments of :func:`~sb3_forger.hierarchy.extract_chain`.
    """
    from sb3_forger.hierarchy.crafter import CRAFTER_CRAFT_ACTIONS

    return dict(craft_actions=CRAFTER_CRAFT_ACTIONS, min_trajectories=max(1, settings.n_demos // 2))


def _resolve_chain(chain: Any, demos: str, settings: CrafterSettings) -> Tuple[Any, List[int]]:
    """The chain (extracted for ``"extract"``) and its subgoals that no demonstration segment reaches."""
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.hierarchy import extract_chain, slice_demonstrations
    from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS, CRAFTER_VITALS

    episodes = load_demonstrations(demos)
    if isinstance(chain, str) and chain == "extract":
        chain = extract_chain(episodes, keys=CRAFTER_ITEMS, ignore=CRAFTER_VITALS, **extract_kwargs(settings))
    segments = slice_demonstrations(episodes, chain, keys=CRAFTER_ITEMS)
    return chain, [i for i, parts in enumerate(segments) if not parts]


def fight_fragments(
    episodes: Sequence[Any], window: int = FIGHT_WINDOW, achievements: Sequence[str] = FIGHT_ACHIEVEMENTS
) -> List[Any]:
    """
    The demonstrator's won fights: for every step whose info counts one more defeated creature, the ``window`` steps
    that end with it (fewer at the start of an episode). Overlapping windows merge into one fragment. A fragment that
    runs to the end of a terminated episode is terminated; any other ends as a cut.

    :param episodes: Demonstrations recorded with their infos (``info["achievements"]`` counts, as
        :class:`~sb3_forger.envs.crafter.CrafterEnv` gives them).
    :param window: Steps per fight.
    :param achievements: The achievements that count a won fight.
    :return: The fragments, as :class:`~sb3_forger.demonstrations.Episode` s in the demonstrations' order.
    """
    if int(window) < 1:
        raise ValueError(f"window={window} must be >= 1 (steps per fight)")
    fragments: List[Any] = []
    for i, episode in enumerate(episodes):
        if episode.infos is None or any("achievements" not in info for info in episode.infos):
            raise ValueError(
                f"demonstrations[{i}] has no achievements in its infos: fights are found by them (record the "
                "demonstrations from CrafterEnv and save them with include_infos=True)"
            )
        # achievement counts start at 0 in a new world: the first step that defeats a creature raises them from 0
        won = np.array([sum(info["achievements"].get(name, 0) for name in achievements) for info in episode.infos])
        ends = np.flatnonzero(np.diff(won, prepend=0) > 0)
        covering = np.zeros(len(episode) + 1, dtype=np.int64)  # +1 where a window starts, -1 one past its end
        np.add.at(covering, np.maximum(ends - int(window) + 1, 0), 1)
        np.add.at(covering, ends + 1, -1)
        covered = np.concatenate([[0], np.cumsum(covering[:-1]) > 0, [0]]).astype(np.int8)
        starts_stops = np.flatnonzero(np.diff(covered)).reshape(-1, 2)
        fragments.extend(episode.steps(int(start), int(stop)) for start, stop in starts_stops)
    return fragments


def build_hierarchy(
    chain: Any,
    demos: str,
    settings: CrafterSettings,
    seed: int,
    augmentation: bool = True,
    decrease_penalty: Optional[Mapping[str, float]] = None,
    shared_demonstrations: Optional[Sequence[Any]] = None,
) -> Any:
    """
    The benchmark's :class:`~sb3_forger.hierarchy.HierarchicalForgER` (not trained yet).

    :param chain: A :class:`~sb3_forger.hierarchy.SubgoalChain`, or ``"extract"`` for the chain extracted from ``demos``.
    :param demos: Path of the demonstration file.
    :param settings: The settings.
    :param seed: Seed of the hierarchy and its models.
    :param augmentation: Task-specific augmentation in the subgoals' imitating phases.
    :param decrease_penalty: The hierarchy's ``decrease_penalty`` (None: the paper's pseudo-rewards).
    :param shared_demonstrations: The hierarchy's ``shared_demonstrations`` (None: none).
    :return: The hierarchy, its demonstration stores filled.
    """
    from sb3_forger.hierarchy import HierarchicalForgER

    # a subgoal without demonstration segments has nothing to imitate: it learns from its own experience only
    chain, without_demos = _resolve_chain(chain, demos, settings)
    return HierarchicalForgER(
        _train_env(settings),
        chain,
        demonstrations=demos,
        model_kwargs=forger_kwargs(settings, settings.subgoal_pretrain_steps),
        subgoal_kwargs={i: {"pretrain_steps": 0} for i in without_demos},
        augmentation=augmentation,
        decrease_penalty=decrease_penalty,
        shared_demonstrations=shared_demonstrations,
        seed=seed,
    )


def _train(spec: CrafterRunSpec, demos: str) -> Tuple[Any, Callable[[Dict[str, np.ndarray], bool], int], Dict[str, Any]]:
    """Build and train the run's agent; return it, its greedy actor and what to record about it."""
    from stable_baselines3 import DQN

    from sb3_forger import ForgERDQN
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.hierarchy import SubgoalChain

    settings, method, seed = spec.settings, spec.method, spec.seed
    info: Dict[str, Any] = {}
    if method in HIERARCHICAL_METHODS or method in CRAFTER_EXPERIMENTS["ablation"]:
        if method.startswith("hier-extract"):
            chain: Any = "extract"
        else:
            chain = SubgoalChain.load(EDITED_CHAIN_PATH)
            if method.startswith("stone-"):
                chain = stone_chain(chain)
        penalty = {"health": HEALTH_PENALTY} if method.endswith("-health") else None
        fights = fight_fragments(load_demonstrations(demos)) if method.endswith("-fights") else None
        agent = build_hierarchy(
            chain,
            demos,
            settings,
            seed,
            augmentation=method != "stone-aug-off",
            decrease_penalty=penalty,
            shared_demonstrations=fights or None,  # no fight in the demonstrations: nothing to share
        )
        info["decrease_penalty"] = agent.decrease_penalty
        if fights is not None:
            info["shared_fragments"] = len(fights)
            info["shared_steps"] = int(sum(len(fragment) for fragment in fights))
        info["chain"] = str(agent.chain)
        info["chain_subgoals"] = [{"item": g.item, "count": g.count} for g in agent.chain]
        info["subgoal_segments"] = [len(segments) for segments in agent.subgoal_demonstrations]
        budget = settings.ablation_budget if spec.experiment == "ablation" else settings.budget
        agent.learn(budget, log_interval=None)
        reached = list(agent.subgoals_reached_buffer)
        info["train_subgoals_reached_last_episodes"] = reached
        info["train_episodes"] = int(agent._episode_num)
        return agent, _hierarchy_actor(agent), info
    if method == "forger":
        agent = ForgERDQN(
            "MultiInputPolicy",
            _flat_env(settings),
            demonstrations=flat_demonstrations(demos, settings),
            seed=seed,
            **forger_kwargs(settings, settings.pretrain_steps),
        )
    elif method == "dqn":
        agent = DQN(
            "MultiInputPolicy",
            _flat_env(settings),
            seed=seed,
            exploration_fraction=0.1,
            exploration_initial_eps=1.0,
            exploration_final_eps=0.01,
            **_shared_kwargs(settings),
        )
    else:
        raise ValueError(f"method {method!r} is not trained")
    agent.learn(settings.budget, log_interval=None)
    info["train_episodes"] = int(agent._episode_num)
    return agent, model_actor(agent), info


def execute_crafter_run(spec: CrafterRunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """
    Train and evaluate one Crafter run; return its record (what its JSON file holds). Runs in a worker process.

    :param spec: The run.
    :param data_dir: Folder of the demonstrations (default ``benchmarks/demos`` of the repository).
    :return: The record: the spec, ``success`` (tech tree achievement -> evaluation episodes that obtained it),
        ``achievement_rates``, ``crafter_score``, ``final_return`` (mean evaluation return), the per-episode
        ``episodes``, ``train`` details and timings.
    """
    warnings.filterwarnings("ignore")
    th.set_num_threads(1)
    settings = spec.settings
    data_dir = data_dir or os.path.join(os.path.dirname(EDITED_CHAIN_PATH), "demos")
    start = time.time()
    demos = ensure_crafter_demonstrations(settings, data_dir)
    demos_seconds = time.time() - start
    ablation = spec.experiment == "ablation"
    seeds = settings.eval_seeds[: settings.ablation_eval_episodes] if ablation else settings.eval_seeds
    max_steps = settings.ablation_eval_max_steps if ablation else settings.eval_max_steps
    train_start = time.time()
    info: Dict[str, Any] = {}
    act: Callable[[Dict[str, np.ndarray], bool], int]
    start_episode: Optional[Callable[[gym.Env], None]] = None
    env: Optional[gym.Env] = None  # None: evaluate_policy_on_pool makes (and closes) its own
    train_seconds = 0.0
    if spec.method == "demonstrator":
        env = gym.make(ENV_ID, max_episode_steps=max_steps)
        demonstrator = _demonstrator(env, settings, settings.eval_first_seed + spec.seed)
        act = lambda obs, _start: int(demonstrator(obs))  # noqa: E731
        start_episode = lambda _env: demonstrator.start_episode()  # noqa: E731
    elif spec.method == "random":
        rng = np.random.default_rng(settings.eval_first_seed + spec.seed)
        act = lambda _obs, _start: int(rng.integers(17))  # noqa: E731
    else:
        _agent, greedy, info = _train(spec, demos)
        train_seconds = time.time() - train_start
        act = epsilon_greedy(greedy, settings.eval_epsilon, 17, settings.eval_first_seed + spec.seed)
    eval_start = time.time()
    episodes = evaluate_policy_on_pool(act, seeds, max_steps, start_episode, env=env)
    if env is not None:
        env.close()
    eval_seconds = time.time() - eval_start
    summary = summarize_episodes(episodes)
    return {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "grid": spec.grid,
        "experiment": spec.experiment,
        "method": spec.method,
        "method_label": CRAFTER_METHODS[spec.method],
        "seed": spec.seed,
        "budget": 0 if spec.method in EVALUATION_ONLY else (settings.ablation_budget if ablation else settings.budget),
        "eval_seeds": [int(s) for s in seeds],
        "eval_max_steps": max_steps,
        **summary,
        "final_return": summary["return_mean"],
        "train": to_jsonable(info, other=repr),
        "episodes": episodes,
        "wall_seconds": {"demonstrations": demos_seconds, "train": train_seconds, "eval": eval_seconds},
        "versions": library_versions(),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def load_crafter_records(results_dir: str) -> List[Dict[str, Any]]:
    """
    Every Crafter run file under ``<results_dir>/runs`` (files of other formats are skipped).

    :param results_dir: The results folder (e.g. ``benchmarks/results/crafter``).
    :return: The records, sorted by run id.
    """
    records = []
    runs = os.path.join(results_dir, "runs")
    for folder, _dirs, files in os.walk(runs):
        for name in sorted(files):
            if not name.endswith(".json"):
                continue
            with open(os.path.join(folder, name)) as file:
                record = json.load(file)
            if record.get("format") == RUN_FORMAT and record.get("grid", "").startswith("crafter"):
                records.append(record)
    return sorted(records, key=lambda record: record["run_id"])


# ----------------------------------------------------------------------------------------------------------------
# Aggregation
# ----------------------------------------------------------------------------------------------------------------

DEEP_ITEMS: Tuple[str, ...] = ("make_stone_pickaxe", "collect_iron", "make_iron_pickaxe")
"""The deep items of the target: the hierarchy should obtain them in clearly more episodes than the flat agents."""


def two_proportion_z(k1: int, n1: int, k2: int, n2: int) -> float:
    """
    The pooled two-proportion z statistic of ``k1/n1`` against ``k2/n2`` (0 when both shares are 0 or both 1).

    :param k1: Successes of the first sample.
    :param n1: Size of the first sample.
    :param k2: Successes of the second sample.
    :param n2: Size of the second sample.
    :return: ``(k1/n1 - k2/n2) / sqrt(p (1 - p) (1/n1 + 1/n2))`` with ``p = (k1 + k2) / (n1 + n2)``.
    """
    if n1 < 1 or n2 < 1 or not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"two_proportion_z needs 0 <= k <= n and n >= 1, got {k1}/{n1} and {k2}/{n2}")
    pooled = (k1 + k2) / (n1 + n2)
    variance = pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2)
    if variance <= 0.0:
        return 0.0
    return float((k1 / n1 - k2 / n2) / np.sqrt(variance))


def aggregate_crafter(records: Sequence[Mapping[str, Any]], z_threshold: float = 1.96) -> Dict[str, Any]:
    """
    The tables of the Crafter report, from run records (see :func:`load_crafter_records`).

    :param records: The records.
    :param z_threshold: "Clearly more" means a pooled two-proportion z statistic of at least this (1.96: a two-sided
        5% test).
    :return: ``main`` (one row per method of ``main`` with runs: ``seeds``, ``n_episodes`` summed over its seeds,
        ``success`` summed over seeds, ``crafter_score`` (mean over seeds), ``return_mean``, ``length_mean``,
        ``deaths``, ``death_causes`` and ``death_cause_episodes`` (see :func:`_death_causes`), ``first_step_median``
        (see :func:`median_first_steps`), ``budget``,
        ``train_seconds``, ``eval_seconds``), ``ablation`` (per arm: ``seeds``, per seed ``stone`` / ``n``, totals,
        death causes as in ``main``), ``verdicts`` (per hierarchical method against each flat one: per deep item the
        counts, the z statistic and whether it is clearly more), ``first_subgoals`` (per hierarchy whose chain starts
        with a collected item: ``item``, ``count``, per method ``collected`` = the evaluation episodes that collected
        the item at least ``count`` times and ``n``, and ``train_past_first`` of the ``train_episodes`` recorded at the
        end of its training) and ``settings`` (those of the records).
    """
    by_method: Dict[str, List[Mapping[str, Any]]] = {}
    for record in records:
        by_method.setdefault(record["method"], []).append(record)
    main = []
    for method in CRAFTER_EXPERIMENTS["main"]:
        runs = sorted(by_method.get(method, []), key=lambda r: r["seed"])
        if not runs:
            continue
        success = {item: int(sum(r["success"][item] for r in runs)) for item in TECH_TREE}
        main.append(
            {
                "method": method,
                "label": CRAFTER_METHODS[method],
                "seeds": [int(r["seed"]) for r in runs],
                "n_episodes": int(sum(r["n_episodes"] for r in runs)),
                "success": success,
                "crafter_score": float(np.mean([r["crafter_score"] for r in runs])),
                "return_mean": float(np.mean([r["return_mean"] for r in runs])),
                "length_mean": float(np.mean([r["length_mean"] for r in runs])),
                "deaths": int(sum(r["deaths"] for r in runs)),
                **_death_causes(runs),
                "first_step_median": median_first_steps([e for r in runs for e in r.get("episodes", [])]),
                "budget": int(runs[0]["budget"]),
                "train_seconds": float(sum(r["wall_seconds"]["train"] for r in runs)),
                "eval_seconds": float(sum(r["wall_seconds"]["eval"] for r in runs)),
                "chain": runs[0].get("train", {}).get("chain"),
            }
        )
    ablation = []
    for method in CRAFTER_EXPERIMENTS["ablation"]:
        runs = sorted(by_method.get(method, []), key=lambda r: r["seed"])
        if not runs:
            continue
        per_seed = [
            {"seed": int(r["seed"]), "stone": int(r["success"][ABLATION_ITEM]), "n": int(r["n_episodes"])} for r in runs
        ]
        ablation.append(
            {
                "method": method,
                "label": CRAFTER_METHODS[method],
                "seeds": [row["seed"] for row in per_seed],
                "per_seed": per_seed,
                "stone": int(sum(row["stone"] for row in per_seed)),
                "n_episodes": int(sum(row["n"] for row in per_seed)),
                "wood": int(sum(r["success"]["collect_wood"] for r in runs)),
                "wood_pickaxe": int(sum(r["success"]["make_wood_pickaxe"] for r in runs)),
                **_death_causes(runs),
                "budget": int(runs[0]["budget"]),
            }
        )
    rows = {row["method"]: row for row in main}
    verdicts = []
    for hier in HIERARCHICAL_METHODS:
        if hier not in rows:
            continue
        comparisons = []
        for flat in FLAT_METHODS:
            if flat not in rows:
                continue
            a, b = rows[hier], rows[flat]
            items = []
            for item in DEEP_ITEMS:
                z = two_proportion_z(a["success"][item], a["n_episodes"], b["success"][item], b["n_episodes"])
                items.append(
                    {
                        "item": item,
                        "hier": a["success"][item],
                        "flat": b["success"][item],
                        "z": z,
                        "clearly_more": bool(a["success"][item] > b["success"][item] and z >= z_threshold),
                    }
                )
            comparisons.append({"flat": flat, "items": items, "held": all(i["clearly_more"] for i in items)})
        verdicts.append(
            {
                "hier": hier,
                "comparisons": comparisons,
                "held": bool(len(comparisons) == len(FLAT_METHODS) and all(c["held"] for c in comparisons)),
            }
        )
    settings = sorted({json.dumps(r["spec"]["settings"], sort_keys=True) for r in records})
    return {
        "main": main,
        "ablation": ablation,
        "verdicts": verdicts,
        "first_subgoals": _first_subgoals(by_method, [row["method"] for row in main]),
        "z_threshold": z_threshold,
        "settings": [json.loads(s) for s in settings],
    }


def median_first_steps(episodes: Sequence[Mapping[str, Any]]) -> Optional[Dict[str, Optional[float]]]:
    """
    How soon each tech-tree item came: per item, the median over the episodes that obtained it of the episode step at
    which it first did (``first_step`` of :func:`evaluate_policy_on_pool`), ``None`` for an item no episode obtained.

    :param episodes: Evaluation episodes, pooled over seeds.
    :return: Item -> median step, or ``None`` when the episodes did not record first steps (older run files).
    """
    if not episodes or any("first_step" not in episode for episode in episodes):
        return None
    steps: Dict[str, Optional[float]] = {}
    for item in TECH_TREE:
        firsts = [episode["first_step"][item] for episode in episodes if item in episode["first_step"]]
        steps[item] = float(np.median(firsts)) if firsts else None
    return steps


def _death_causes(runs: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    ``death_causes`` (cause -> deaths, summed over the runs whose episodes recorded causes, ``None`` when none did)
    and ``death_cause_episodes`` (the evaluation episodes of those runs).
    """
    recorded = [r for r in runs if "death_causes" in r]
    if not recorded:
        return {"death_causes": None, "death_cause_episodes": 0}
    return {
        "death_causes": {cause: int(sum(r["death_causes"][cause] for r in recorded)) for cause in HEALTH_LOSS_CAUSES},
        "death_cause_episodes": int(sum(r["n_episodes"] for r in recorded)),
    }


def _first_subgoals(by_method: Mapping[str, Sequence[Mapping[str, Any]]], methods: Sequence[str]) -> List[Dict[str, Any]]:
    """
    Per hierarchical method whose chain starts with a collected item (``item x count``): for every method, the
    evaluation episodes that collected that item at least ``count`` times (an upper bound on the episodes whose
    inventory reached the subgoal, since crafting spends items), and the hierarchy's last training episodes that got
    past its first subgoal.
    """
    rows = []
    for hier in HIERARCHICAL_METHODS:
        runs = by_method.get(hier, [])
        subgoals = runs[0].get("train", {}).get("chain_subgoals") if runs else None
        if not subgoals:
            continue
        item, count = str(subgoals[0]["item"]), int(subgoals[0]["count"])
        achievement = f"collect_{item}"
        collected = {}
        for method in methods:
            episodes = [episode for run in by_method[method] for episode in run.get("episodes", [])]
            if episodes and achievement in episodes[0]["achievements"]:
                hits = sum(episode["achievements"][achievement] >= count for episode in episodes)
                collected[method] = {"episodes": int(hits), "n": len(episodes)}
        if not collected:
            continue
        reached = [int(n) for run in runs for n in run.get("train", {}).get("train_subgoals_reached_last_episodes", [])]
        rows.append(
            {
                "hier": hier,
                "item": item,
                "count": count,
                "collected": collected,
                "train_past_first": sum(n >= 1 for n in reached),
                "train_episodes": len(reached),
            }
        )
    return rows


def missing_runs(records: Sequence[Mapping[str, Any]], methods: Optional[Sequence[str]] = None) -> List[str]:
    """
    The runs of the committed plan (``python benchmarks/crafter_hierarchy.py``: :func:`crafter_runs` with its defaults;
    the smoke plan when every record is a smoke run) that have no record yet.

    :param records: The records.
    :param methods: Only the runs of these methods (default: every method of the plan). A plan kept from before a
        method was added passes the methods it has runs of, so that the newer method is not listed as missing there.
    :return: Their run ids, in run order.
    """
    smoke = bool(records) and all(r.get("grid") == "crafter-smoke" for r in records)
    grid = "crafter-smoke" if smoke else "crafter"
    done = {r["run_id"] for r in records if r.get("grid") == grid}
    return [spec.run_id for spec in crafter_runs(smoke=smoke, methods=methods) if spec.run_id not in done]
