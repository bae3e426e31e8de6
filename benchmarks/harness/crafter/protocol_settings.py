"""The settings and runs of the Crafter benchmark's ``protocol`` experiment (crafter's own evaluation protocol)."""

import dataclasses
import os
from typing import Any, ClassVar, Dict, List, Optional, Sequence, Tuple

from harness.crafter.constants import (
    PROTOCOL_DEMO_ENV_ID,
    PROTOCOL_ENV_ID,
    PROTOCOL_EVAL_ENV_ID,
    PROTOCOL_EXPERIMENT,
    PROTOCOL_HIERARCHY_METHODS,
    PROTOCOL_METHODS,
    PROTOCOL_SEEDS,
    PROTOCOL_SURVIVAL,
)
from harness.crafter.settings import CrafterSettings, _check_crafter_id
from sb3_forger.hierarchy.survival import SurvivalOption

__all__ = [
    "PROTOCOL_SMOKE_SETTINGS",
    "PROTOCOL_STANDARD_SETTINGS",
    "ProtocolRunSpec",
    "ProtocolSettings",
    "HIERARCHY_ONLY_SETTINGS",
    "IMITATION_FREE_SETTINGS",
    "LEFT_OUT_AT",
    "SURVIVAL_ONLY_SETTINGS",
    "partial_stats_path",
    "progress_log_folder",
    "protocol_runs",
    "unrecorded_settings",
]


@dataclasses.dataclass(frozen=True)
class ProtocolSettings(CrafterSettings):
    """
    The settings of the ``protocol`` runs: the Crafter benchmark's (:class:`~harness.crafter.settings.CrafterSettings`,
    whose ``budget`` is here crafter's 1M env steps and ``train_max_steps`` crafter's 10000-step episodes) and these.
    The ``ablation_*`` fields are not used.

    :param env_id: The training env (crafter's own reward).
    :param eval_env_id: The env of the evaluation table (the pool's worlds, cut at ``eval_max_steps``).
    :param stats_interval: Env steps between two writes of the run's side file of training-episode statistics.
    :param mlp_width: Units of each hidden layer of every agent's MLP (the observation is symbolic: no CNN).
    :param mlp_depth: Hidden layers of that MLP.
    :param ppo_n_steps: Env steps per PPO rollout (Stable-Baselines3's default; a smaller one for smoke runs, whose
        budget is smaller than one default rollout).
    :param log_interval: The agent's Stable-Baselines3 log: a CSV row every ``log_interval`` episodes (PPO:
        rollouts), as ``learn(log_interval=...)`` takes it, into ``<run>.progress/progress.csv`` beside the run file
        (a hierarchy logs every model's keys under its prefix, see :meth:`~sb3_forger.hierarchy.HierarchicalForgER.learn`);
        0: no log.
    :param restrict_actions: The hierarchies' ``restrict_actions`` (each model only the craft and place actions of its
        chain entry; the others execute ``noop``).
    :param interruption: The hierarchies' ``interruption`` (what a model's sub-episode does when a survival option
        takes control: ``"resume"``, its waiting step ends where it gets control back; ``"cut"``, it ends there as a
        truncation, as in the runs made before the setting existed). Only ``hier-survival`` runs record it.
    :param survival_vitals: The survival options of ``hier-survival``: the vitals of
        :data:`~harness.crafter.constants.PROTOCOL_SURVIVAL` to keep, comma-separated (``"health,drink,food"`` drops the
        energy option); they keep that tuple's priority order whatever order they are named in.
    :param first_subgoal_pretrain_steps: Imitating-phase steps of the model of the chain's first subgoal (``wood x 9``
        in the protocol's chain), where the others keep ``subgoal_pretrain_steps``; 0: the
        same ``subgoal_pretrain_steps`` as the others.
    :param imitation_cache: A folder where a hierarchy run saves itself after its imitating phase, and where a later
        run whose imitating phase would be the same (:data:`IMITATION_FREE_SETTINGS` aside) loads it instead of
        imitating again; empty: no cache, the imitating phase runs inside ``learn``.
    """

    budget: int = 1_000_000
    train_max_steps: int = 10_000
    # 50k transitions of the symbolic observation are ~0.45 GB per model (observation and next observation): a
    # hierarchy has one model per subgoal and per survival option
    buffer_size: int = 50_000
    # crafter's reward is already small (+1 per new achievement, +-0.1 per health point)
    clip_flat_reward: bool = False
    demo_env_id: str = PROTOCOL_DEMO_ENV_ID
    env_id: str = PROTOCOL_ENV_ID
    eval_env_id: str = PROTOCOL_EVAL_ENV_ID
    stats_interval: int = 50_000
    mlp_width: int = 256
    mlp_depth: int = 2
    ppo_n_steps: int = 2048
    log_interval: int = 0
    restrict_actions: bool = False
    interruption: str = "resume"
    survival_vitals: str = ",".join(option.vital for option in PROTOCOL_SURVIVAL)
    first_subgoal_pretrain_steps: int = 0
    imitation_cache: str = ""

    runs_ablation: ClassVar[bool] = False

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("env_id", "eval_env_id"):
            _check_crafter_id(name, getattr(self, name))
        for name in ("stats_interval", "mlp_width", "mlp_depth", "ppo_n_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ProtocolSettings.{name}={getattr(self, name)} must be >= 1")
        if int(self.first_subgoal_pretrain_steps) < 0:
            raise ValueError(
                f"ProtocolSettings.first_subgoal_pretrain_steps={self.first_subgoal_pretrain_steps} must be >= 0 (0: "
                "subgoal_pretrain_steps, as every other subgoal)"
            )
        if int(self.log_interval) < 0:
            raise ValueError(f"ProtocolSettings.log_interval={self.log_interval} must be >= 0 (0: no log)")
        if self.interruption not in ("resume", "cut"):
            raise ValueError(f"ProtocolSettings.interruption={self.interruption!r} must be 'resume' or 'cut'")
        known = [option.vital for option in PROTOCOL_SURVIVAL]
        named = self._named_vitals()
        if any(vital not in known for vital in named) or len(set(named)) != len(named):
            raise ValueError(
                f"ProtocolSettings.survival_vitals={self.survival_vitals!r} must name each of its vitals once, "
                f"comma-separated, from {','.join(known)}"
            )

    def _named_vitals(self) -> List[str]:
        return [vital.strip() for vital in str(self.survival_vitals).split(",")]

    @property
    def survival_options(self) -> Tuple[SurvivalOption, ...]:
        """The survival options of ``hier-survival``: those of ``survival_vitals``, in priority order."""
        named = self._named_vitals()
        return tuple(option for option in PROTOCOL_SURVIVAL if option.vital in named)

    def to_dict(self) -> Dict[str, Any]:
        """
        The settings as JSON types; those of :data:`LEFT_OUT_AT` left out at that value, and ``survival_vitals`` when
        it keeps every option, as in the run files written before they existed.
        """
        fields = super().to_dict()
        for name, value in LEFT_OUT_AT.items():
            if fields[name] == value:
                del fields[name]
        if self.survival_options == PROTOCOL_SURVIVAL:
            del fields["survival_vitals"]
        return fields

    @property
    def net_arch(self) -> List[int]:
        """The hidden layers of every agent's MLP."""
        return [int(self.mlp_width)] * int(self.mlp_depth)


#: the settings a hierarchy's imitating phase does not depend on (the run applies them outside its models, after the
#: imitating phase): runs that differ only in these share one entry of the ``imitation_cache``
IMITATION_FREE_SETTINGS = (
    "budget",
    "train_max_steps",
    "eval_first_seed",
    "eval_episodes",
    "eval_max_steps",
    "eval_epsilon",
    "ablation_budget",
    "ablation_eval_episodes",
    "ablation_eval_max_steps",
    "stats_interval",
    "log_interval",
    "restrict_actions",
    "interruption",
    "imitation_cache",
    "ppo_n_steps",
    "pretrain_steps",
    "clip_flat_reward",
)

#: the settings a run file leaves out at these values: the values of the runs made before each setting existed
LEFT_OUT_AT: Dict[str, Any] = {
    "log_interval": 0,
    "restrict_actions": False,
    "interruption": "cut",
    "first_subgoal_pretrain_steps": 0,
    "imitation_cache": "",
}

#: the settings only ``hier-survival`` runs record (the other methods have no survival options, so their run files
#: stay current whatever these are)
SURVIVAL_ONLY_SETTINGS = ("interruption", "survival_vitals")

#: the settings only the hierarchies' runs record, for the same reason (``subgoal_pretrain_steps`` is recorded by
#: every run, as it has been since the first ones)
HIERARCHY_ONLY_SETTINGS = ("restrict_actions", "first_subgoal_pretrain_steps", "imitation_cache")


def unrecorded_settings(method: str) -> Tuple[str, ...]:
    """
    The settings a method's run files never record, as it does not use them: :data:`SURVIVAL_ONLY_SETTINGS` but for
    ``hier-survival``, :data:`HIERARCHY_ONLY_SETTINGS` but for the hierarchies.
    """
    unrecorded = () if method == "hier-survival" else SURVIVAL_ONLY_SETTINGS
    return unrecorded + (() if method in PROTOCOL_HIERARCHY_METHODS else HIERARCHY_ONLY_SETTINGS)


PROTOCOL_STANDARD_SETTINGS = ProtocolSettings()
"""The settings of the protocol's results (``python benchmarks/crafter_protocol.py``)."""

PROTOCOL_SMOKE_SETTINGS = ProtocolSettings(
    budget=300,
    train_max_steps=60,
    eval_episodes=2,
    eval_max_steps=30,
    n_demos=2,
    demo_max_steps=150,
    pretrain_steps=4,
    subgoal_pretrain_steps=2,
    demo_ratio_episodes=2,
    buffer_size=300,
    learning_starts=20,
    batch_size=4,
    target_update_interval=50,
    stats_interval=100,
    mlp_width=32,
    ppo_n_steps=64,
)
"""A tiny budget that runs every method in a few minutes (tests, a first check of a set-up)."""


@dataclasses.dataclass(frozen=True)
class ProtocolRunSpec:
    """
    One ``protocol`` run, as :func:`harness.runner.run_grid` takes it (``run_id`` and ``to_dict``).

    :param grid: ``"crafter-protocol"`` or ``"crafter-protocol-smoke"``.
    :param method: A key of :data:`~harness.crafter.constants.PROTOCOL_METHODS`.
    :param seed: The run's seed.
    :param settings: The settings.
    """

    grid: str
    method: str
    seed: int
    settings: ProtocolSettings

    def __post_init__(self) -> None:
        if self.method not in PROTOCOL_METHODS:
            raise ValueError(f"unknown protocol method {self.method!r}: choose one of {list(PROTOCOL_METHODS)}")

    @property
    def experiment(self) -> str:
        """Always :data:`~harness.crafter.constants.PROTOCOL_EXPERIMENT`."""
        return PROTOCOL_EXPERIMENT

    @property
    def run_id(self) -> str:
        """``protocol/<method>/seed<k>``."""
        return f"{PROTOCOL_EXPERIMENT}/{self.method}/seed{self.seed}"

    def to_dict(self) -> Dict[str, Any]:
        """
        The spec as stored in the run's file; :data:`SURVIVAL_ONLY_SETTINGS` only for ``hier-survival``, the one
        method with survival options, and :data:`HIERARCHY_ONLY_SETTINGS` only for the hierarchies, so the other
        methods' run files stay current whatever those settings are.
        """
        settings = self.settings.to_dict()
        for name in unrecorded_settings(self.method):
            settings.pop(name, None)
        return {
            "grid": self.grid,
            "experiment": PROTOCOL_EXPERIMENT,
            "method": self.method,
            "seed": self.seed,
            "settings": settings,
        }


def partial_stats_path(results_dir: str, run_id: str) -> str:
    """
    The side file of a run's training-episode statistics: ``<results_dir>/runs/<run_id>.partial.json``, beside the
    run's file (``<run_id>.json``, see :func:`harness.runner.run_path`).
    """
    return os.path.join(results_dir, "runs", run_id + ".partial.json")


def progress_log_folder(results_dir: str, run_id: str) -> str:
    """
    The folder of a run's Stable-Baselines3 log (``ProtocolSettings.log_interval``):
    ``<results_dir>/runs/<run_id>.progress``, beside the run's file.
    """
    return os.path.join(results_dir, "runs", run_id + ".progress")


def protocol_runs(
    seeds: Sequence[int] = PROTOCOL_SEEDS,
    methods: Optional[Sequence[str]] = None,
    smoke: bool = False,
    settings: Optional[ProtocolSettings] = None,
) -> List[ProtocolRunSpec]:
    """
    The protocol's runs, seed by seed, each seed's methods in :data:`~harness.crafter.constants.PROTOCOL_METHODS`
    order (so that a stopped grid has whole seeds of every method).

    :param seeds: The seeds.
    :param methods: Only these methods (default all).
    :param smoke: Use :data:`PROTOCOL_SMOKE_SETTINGS` (grid ``crafter-protocol-smoke``).
    :param settings: Settings (default :data:`PROTOCOL_STANDARD_SETTINGS`, or the smoke ones).
    :return: The runs.
    """
    unknown = sorted(set(methods or ()) - set(PROTOCOL_METHODS))
    if unknown:
        raise ValueError(f"unknown protocol methods {unknown}: choose from {list(PROTOCOL_METHODS)}")
    if len(set(seeds)) != len(seeds) or any(int(s) < 0 for s in seeds):
        raise ValueError(f"seeds={list(seeds)}: give distinct non-negative seeds")
    chosen = settings or (PROTOCOL_SMOKE_SETTINGS if smoke else PROTOCOL_STANDARD_SETTINGS)
    grid = "crafter-protocol-smoke" if smoke else "crafter-protocol"
    return [
        ProtocolRunSpec(grid, method, int(seed), chosen)
        for seed in seeds
        for method in PROTOCOL_METHODS
        if methods is None or method in methods
    ]
