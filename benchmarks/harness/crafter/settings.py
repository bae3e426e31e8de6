"""The Crafter benchmark's settings and its runs."""

import dataclasses
from typing import Any, ClassVar, Dict, List, Optional, Sequence, TypeVar

from harness.crafter.constants import CRAFTER_EXPERIMENTS, CRAFTER_METHODS, ENV_ID, EVALUATION_ONLY
from sb3_forger.envs.crafter import CRAFTER_ENV_IDS

# ----------------------------------------------------------------------------------------------------------------
# Settings and runs
# ----------------------------------------------------------------------------------------------------------------


SettingsT = TypeVar("SettingsT", bound="CrafterSettings")


def _check_crafter_id(name: str, value: object) -> None:
    """Raise unless ``value`` is one of the registered Crafter ids (pixel or symbolic)."""
    if value not in CRAFTER_ENV_IDS:
        raise ValueError(f"{name}={value!r} must be a registered Crafter id: one of {sorted(CRAFTER_ENV_IDS)}")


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
    :param margin_temperature: Temperature of the large-margin loss's max over actions (``ForgERDQN``'s
        ``margin_temperature``): 0 is DQfD's hard max, which every committed Crafter run used; ForgERDQN's own default
        became the smooth max later, so the benchmark names the value it trains with instead of inheriting it.
    :param demo_env_id: The registered env the demonstrations are recorded on (part of their file name unless it is
        :data:`~harness.crafter.constants.ENV_ID`, so that pixel and symbolic demonstrations never mix).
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
    margin_temperature: float = 0.0
    demo_env_id: str = ENV_ID

    #: whether runs of these settings include the ablation (whose fields are then checked against the pool)
    runs_ablation: ClassVar[bool] = True

    def __post_init__(self) -> None:
        may_be_zero = ("budget", "ablation_budget", "pretrain_steps", "subgoal_pretrain_steps", "learning_starts")
        # the fields of this class only: a subclass checks the fields it adds
        for field in dataclasses.fields(CrafterSettings):
            value = getattr(self, field.name)
            if field.name == "clip_flat_reward":
                if not isinstance(value, bool):
                    raise ValueError(f"CrafterSettings.clip_flat_reward={value!r} must be True or False")
            elif field.name == "demo_env_id":
                _check_crafter_id(field.name, value)
            elif field.name == "margin_temperature":
                if float(value) < 0.0:
                    raise ValueError(f"CrafterSettings.margin_temperature={value} must be >= 0 (0 is the hard max)")
            elif field.name in ("eval_epsilon", "demo_noise", "demo_ratio_floor", "learning_rate"):
                if not 0.0 <= float(value) <= 1.0:
                    raise ValueError(f"CrafterSettings.{field.name}={value} must lie in [0, 1]")
            elif field.name in may_be_zero or field.name.endswith("_first_seed"):
                if int(value) < 0:
                    raise ValueError(f"CrafterSettings.{field.name}={value} must be >= 0")
            elif int(value) < 1:
                raise ValueError(f"CrafterSettings.{field.name}={value} must be >= 1")
        if self.runs_ablation and self.ablation_eval_episodes > self.eval_episodes:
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

        ``demo_ratio_floor`` and ``margin_temperature`` are left out at 0, and ``demo_env_id`` at
        :data:`~harness.crafter.constants.ENV_ID`: run files written before they existed ran with those values, and their
        stored settings must keep matching the settings that would rerun them.
        """
        fields = dataclasses.asdict(self)
        for name in ("demo_ratio_floor", "margin_temperature"):
            if fields[name] == 0.0:
                del fields[name]
        if fields["demo_env_id"] == ENV_ID:
            del fields["demo_env_id"]
        return fields

    def with_assignments(self: SettingsT, assignments: Sequence[str]) -> SettingsT:
        """
        These settings with some fields replaced, from ``name=value`` strings (the command line's ``--set``).

        :param assignments: For example ``["budget=200000", "buffer_size=100000", "clip_flat_reward=false"]``.
        :return: The new settings (validated like any other).
        """
        names = sorted(field.name for field in dataclasses.fields(self))
        kinds = {bool: "true or false", int: "an integer", float: "a number", str: "a name"}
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
