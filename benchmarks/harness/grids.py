"""
What the benchmark runs: grids of runs, each run one (experiment, environment, demonstrations, method, seed).

``paper`` holds the paper's comparisons at budgets that fit a small machine:

- ``tiers``: LunarLander with demonstrations of the high, medium and low tiers (the paper's return bands); per tier
  ForgER with budget-matched forgetting, forgetting until episode 500 and 2500 (the paper's values, which this
  budget never reaches: their share is still high at the end), forget at once, a constant share 0.5, DQfD, SQIL,
  BC, and DQN from scratch once;
- ``discretization``: continuous LunarLander and CarRacing experts relabelled to 4 discrete actions; ForgER, DQfD,
  a fixed share 0.1, BC and GAIL (the on-policy stand-in for POfD);
- ``classic``: CartPole, MountainCar and Acrobot with high- and low-tier demonstrations; ForgER, DQfD and DQN.

``ablation`` runs each lever of the loss alone (the reward scale that lets the margin imitate, the per-buffer
importance weights with the batch-normalized margin) and neither, on the LunarLander tiers.

``learners`` runs the second learner, ForgERQRDQN, and sb3-contrib's QR-DQN from scratch on the LunarLander high and low
tiers (ForgERDQN's runs of those cells are the paper grid's ``forger``).

``smoke`` is a grid of a few tiny CartPole runs that finishes in minutes (tests and a first check of a set-up).
Runs are ordered seed by seed, so a grid stopped half-way has every cell at a similar number of seeds.
"""

import dataclasses
import functools
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

from harness.methods import METHODS, loss_settings

__all__ = ["GRIDS", "NO_DEMOS", "Cell", "RunSpec", "grid_runs"]

NO_DEMOS = "none"
"""The ``demos`` filter value of cells without demonstrations (DQN from scratch)."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """
    One comparison cell: a method on an environment with a demonstration dataset, over seeds.

    :param experiment: Experiment name (``"tiers"``, ...).
    :param env: Environment name (also its key in the hyperparameter files).
    :param demos: Dataset name, or ``None`` for methods without demonstrations.
    :param method: Method name (a key of :data:`harness.methods.METHODS`).
    :param budget: Env steps of training.
    :param eval_freq: Env steps between evaluations.
    :param eval_episodes: Episodes per evaluation.
    :param overrides: ``(key, value)`` pairs replacing the ForgER family's hyperparameters (the smoke grid's short
        imitating phase); other methods ignore them.
    """

    experiment: str
    env: str
    demos: Optional[str]
    method: str
    budget: int
    eval_freq: int
    eval_episodes: int = 10
    overrides: Tuple[Tuple[str, Any], ...] = ()


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """
    One run: a cell and a seed. Everything that determines the run's result is here (the spec is stored in the
    run's file, and a resumed grid only skips runs whose stored spec is equal).

    :param grid: Grid name.
    :param cell: The cell.
    :param seed: The seed.
    """

    grid: str
    cell: Cell
    seed: int

    @property
    def run_id(self) -> str:
        """``experiment/env/demos/method/seed<k>`` (an env id's ``/`` becomes ``:``)."""
        cell = self.cell
        return "/".join(
            (cell.experiment, cell.env.replace("/", ":"), cell.demos or "no-demos", cell.method, f"seed{self.seed}")
        )

    def to_dict(self) -> Dict[str, Any]:
        """
        The spec as stored in the run's file (JSON types only). ForgER-family runs also store their loss variant
        (:func:`harness.methods.loss_settings`), so a run made with another loss is never counted as done.
        """
        cell = dataclasses.asdict(self.cell)
        cell["overrides"] = dict(self.cell.overrides)
        spec = {"grid": self.grid, "seed": self.seed, **cell}
        if METHODS[self.cell.method].family == "forger":
            spec["loss"] = _loss_settings(self.cell.method, self.cell.env, self.cell.overrides)
        return spec


@functools.lru_cache(maxsize=None)
def _loss_settings(method: str, env: str, overrides: Tuple[Tuple[str, Any], ...]) -> Dict[str, Any]:
    # a grid's status reads every spec: the yaml entry is read once per (method, env, overrides)
    return loss_settings(METHODS[method], env, dict(overrides))


def _cells(
    experiment: str,
    envs: Iterable[Tuple[str, Sequence[str], int, int]],
    demo_methods: Sequence[str],
    plain_methods: Sequence[str] = (),
    eval_episodes: int = 10,
    overrides: Tuple[Tuple[str, Any], ...] = (),
) -> List[Cell]:
    cells = []
    for env, datasets, budget, eval_freq in envs:
        for method in plain_methods:
            cells.append(Cell(experiment, env, None, method, budget, eval_freq, eval_episodes, overrides))
        for demos in datasets:
            for method in demo_methods:
                cells.append(Cell(experiment, env, demos, method, budget, eval_freq, eval_episodes, overrides))
    return cells


_PAPER: List[Cell] = (
    _cells(
        "tiers",
        [("LunarLander-v2", ("lunarlander-high", "lunarlander-medium", "lunarlander-low"), 30_000, 3_000)],
        ("forger", "forger-d500", "forger-d2500", "forget-at-once", "constant-0.5", "dqfd", "sqil", "bc"),
        plain_methods=("dqn", "forger-no-demos"),
    )
    + _cells(
        "classic",
        [
            ("CartPole-v1", ("cartpole-high", "cartpole-low"), 20_000, 2_000),
            ("MountainCar-v0", ("mountaincar-high", "mountaincar-low"), 30_000, 3_000),
            ("Acrobot-v1", ("acrobot-high", "acrobot-low"), 30_000, 3_000),
        ],
        ("forger", "dqfd"),
        plain_methods=("dqn", "forger-no-demos"),
    )
    + _cells(
        "discretization",
        [("sb3_forger/LunarLanderContinuousDiscretized-v0", ("lunarlandercontinuous-high",), 30_000, 3_000)],
        ("forger", "dqfd", "constant-0.1", "bc", "gail"),
    )
    # CarRacing from pixels is by far the slowest cell (CNN updates on 96x96 images): last in every seed
    + _cells(
        "discretization",
        [("sb3_forger/CarRacingDiscretized-v0", ("carracing-high",), 20_000, 5_000)],
        ("forger", "dqfd", "constant-0.1", "bc", "gail"),
    )
)

_SMOKE: List[Cell] = _cells(
    "smoke",
    [("CartPole-v1", ("cartpole-low",), 600, 300)],
    ("forger", "dqfd"),
    plain_methods=("dqn",),
    eval_episodes=2,
    overrides=(("pretrain_steps", 200),),
)

# each lever of the loss alone on the LunarLander tiers; the paper grid's `forger` is both levers, and the runs of
# `forger` with the earlier loss (benchmarks/results/paper-loss1) are neither (the same as `forger-neither-fix`)
_ABLATION: List[Cell] = _cells(
    "tiers",
    [("LunarLander-v2", ("lunarlander-high", "lunarlander-medium", "lunarlander-low"), 30_000, 3_000)],
    ("forger-imitation-fix", "forger-weights-fix", "forger-neither-fix"),
)

# the second learner: ForgERQRDQN against sb3-contrib's QR-DQN from scratch on the high and low tiers; ForgERDQN's
# runs on the same cells are the paper grid's `forger`
_LEARNERS: List[Cell] = _cells(
    "tiers",
    [("LunarLander-v2", ("lunarlander-high", "lunarlander-low"), 30_000, 3_000)],
    ("forger-qrdqn",),
    plain_methods=("qrdqn",),
)

GRIDS: Dict[str, List[Cell]] = {"paper": _PAPER, "ablation": _ABLATION, "learners": _LEARNERS, "smoke": _SMOKE}
"""Grids by name."""


def grid_runs(
    grid: str,
    seeds: Sequence[int],
    experiments: Optional[Sequence[str]] = None,
    methods: Optional[Sequence[str]] = None,
    envs: Optional[Sequence[str]] = None,
    demos: Optional[Sequence[str]] = None,
) -> List[RunSpec]:
    """
    The runs of a grid, seed by seed, optionally restricted to some experiments, methods, environments or
    demonstration datasets.

    :param grid: A key of :data:`GRIDS`.
    :param seeds: Seeds to run.
    :param experiments: Keep only these experiments.
    :param methods: Keep only these methods.
    :param envs: Keep only these environments.
    :param demos: Keep only these datasets (``"none"`` stands for the methods without demonstrations).
    :return: The runs.
    """
    if grid not in GRIDS:
        raise ValueError(f"Unknown grid {grid!r}: choose one of {', '.join(GRIDS)}")
    cells = GRIDS[grid]
    wanted_demos = None if demos is None else [None if name == NO_DEMOS else name for name in demos]
    for name, wanted, field in (
        ("experiment", experiments, "experiment"),
        ("method", methods, "method"),
        ("env", envs, "env"),
        ("demos", wanted_demos, "demos"),
    ):
        if wanted is None:
            continue
        known = {getattr(cell, field) for cell in cells}
        unknown = sorted(str(value) for value in set(wanted) - known)
        if unknown:
            choices = sorted(NO_DEMOS if value is None else value for value in known)
            raise ValueError(f"grid {grid!r} has no {name} {unknown}: choose from {choices}")
        cells = [cell for cell in cells if getattr(cell, field) in wanted]
    unknown_methods = sorted({cell.method for cell in cells} - set(METHODS))
    if unknown_methods:
        raise ValueError(f"grid {grid!r} names unknown methods {unknown_methods}")
    return [RunSpec(grid, cell, seed) for seed in seeds for cell in cells]
