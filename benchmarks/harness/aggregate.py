"""
Aggregation of benchmark run files into per-cell statistics, markdown tables and the paper's claims.

The runner writes one JSON file per finished run (format ``sb3_forger.benchmark.run/1``). A *cell* is one
``(experiment, env, demos, method)`` combination; its runs are its seeds. A *group* is one
``(experiment, env, demos)`` combination, shown as one table and one plot with the methods as rows or curves.
Methods without demonstrations (``dqn``, ``demos`` is ``null``) belong to every demonstration group of their
experiment and environment.

Statistics follow rliable (Agarwal et al. 2021): the point estimate of a cell is the interquartile mean (IQM,
the 25% trimmed mean, :func:`iqm`) of its per-seed scores, and its uncertainty a 95% percentile bootstrap
confidence interval over seeds (:func:`interval_estimate`). rliable itself is used when it can be imported (the
optional ``bench`` extra); otherwise a vectorised numpy implementation of the same bootstrap is used.

Claims (:data:`CLAIM_RULES`) are decided by a deliberately conservative rule: "A beats B" *held* if A's whole
interval lies above B's, is *reversed* if A's whole interval lies below B's, and is otherwise *not resolved*
(the intervals overlap). Against a constant (the demonstrator's mean return) A's interval is compared with the
constant. Non-overlap of two 95% intervals is stricter than a 5% test, so "not resolved" does not mean "no
difference". A claim is only decided when both sides have at least :data:`MIN_SEEDS_TO_DECIDE` seeds; with
fewer, it is *too few seeds* and the sentence gives the point estimates only.

ForgER's loss has versions (:func:`loss_version`): runs of the current loss record it in ``spec["loss"]``, runs of
the earlier loss (version 1) were kept in a folder of their own. :func:`select_cells` takes each cell from one loss
only (the current one as soon as it has a run), the tables say which (:func:`loss_label`), and
:func:`separation_statements` compares cells of the current loss only. :func:`imitation_rows` sets the ForgER
family's imitating phase beside BC, and :func:`ablation_table` with :func:`ablation_sentences` reports the ablation
of the loss's two changes on the LunarLander tiers.
"""

import dataclasses
import functools
import glob
import json
import math
import os
import warnings
from collections import defaultdict
from typing import Any, Dict, Iterable, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np

__all__ = [
    "ABLATION_ARMS",
    "ABLATION_CHANGES",
    "CLAIM_RULES",
    "CURRENT_LOSS_VERSION",
    "DEMONSTRATOR",
    "FORGER_FAMILY",
    "LEARNER_COMPARISONS",
    "LEARNER_METHODS",
    "LOSS_SETTING_NAMES",
    "METRICS",
    "PAPER_GROUPS",
    "RUN_FORMAT",
    "SEPARATION_BASELINES",
    "BenchmarkResultWarning",
    "Claim",
    "ClaimResult",
    "ClaimRule",
    "Interval",
    "ablation_sentences",
    "ablation_table",
    "margin_comparison",
    "aggregate_curve",
    "align_curves",
    "bootstrap_backend",
    "cell_key",
    "cell_table",
    "claims",
    "evaluate_claims",
    "format_agreement",
    "group_keys",
    "group_runs",
    "imitation_rows",
    "interval_estimate",
    "learner_runs",
    "learner_sentences",
    "iqm",
    "load_runs",
    "loss_label",
    "loss_version",
    "markdown_imitation_table",
    "markdown_tables",
    "method_sort_key",
    "paper_claims",
    "select_cells",
    "separation_statements",
    "short_name",
    "tier_name",
]

RUN_FORMAT = "sb3_forger.benchmark.run/1"
#: Scores a cell can be aggregated on: the last evaluation point, and the mean over all evaluation points
#: (area under the learning curve divided by its number of points, a measure of learning speed).
METRICS = ("final_return", "mean_curve_return")
METRIC_NAMES = {"final_return": "final return", "mean_curve_return": "mean return over the learning curve"}
#: Stand-in for the "B" of a claim compared with the demonstrations' mean return instead of a method.
DEMONSTRATOR = "demonstrator"

EXPERIMENT_ORDER = ("tiers", "discretization", "classic")
TIER_ORDER = ("high", "medium", "low")

DEFAULT_REPS = 2000
DEFAULT_SEED = 0
DEFAULT_CONFIDENCE = 0.95

# table and legend order; unknown methods follow, alphabetically
METHOD_ORDER = (
    "forger",
    "forger-d500",
    "forger-d2500",
    "forget-at-once",
    "constant-0.5",
    "constant-0.1",
    "dqfd",
    "forger-no-demos",
    "forger-imitation-fix",
    "forger-weights-fix",
    "forger-neither-fix",
    "forger-qrdqn",
    "dqn",
    "qrdqn",
    "sqil",
    "bc",
    "gail",
)
SHORT_NAMES = {
    "forger": "ForgER",
    "forger-d500": "ForgER (d=500)",
    "forger-d2500": "ForgER (d=2500)",
    "forget-at-once": "forget-at-once",
    "constant-0.5": "constant share 0.5",
    "constant-0.1": "constant share 0.1",
    "dqfd": "DQfD",
    "forger-no-demos": "ForgERDQN without demonstrations",
    "forger-imitation-fix": "ForgER with the reward scale only",
    "forger-weights-fix": "ForgER with the weights fix only",
    "forger-neither-fix": "ForgER with neither fix",
    "forger-qrdqn": "ForgER on QR-DQN",
    "dqn": "DQN",
    "qrdqn": "QR-DQN",
    "sqil": "SQIL",
    "bc": "BC",
    "gail": "GAIL",
    DEMONSTRATOR: "the demonstrator",
}

#: The methods trained by a ForgER learner (family ``"forger"`` of :data:`harness.methods.METHODS`): their
#: loss changed with loss version 2. They open METHOD_ORDER, up to DQN; taken from there rather than imported, so
#: that reading run files needs neither torch nor gymnasium; a test checks that the two lists agree.
FORGER_FAMILY = METHOD_ORDER[: METHOD_ORDER.index("dqn")]
#: The loss version of the runs made with the current code (:data:`harness.methods.LOSS_VERSION`).
CURRENT_LOSS_VERSION = 3
#: The ForgERDQN settings a run of version 2 or later records in ``spec["loss"]``, in the order of its loss label.
LOSS_SETTING_NAMES = ("importance_weights", "margin_normalization", "reward_scale")
#: The loss label of methods that do not train with ForgER's loss (BC, SQIL, GAIL, DQN): reported as they are.
NO_FORGER_LOSS = "—"

Key = Tuple[str, str, Optional[str], str]  # (experiment, env, demos, method)
GroupKey = Tuple[str, str, Optional[str]]  # (experiment, env, demos)


class BenchmarkResultWarning(UserWarning):
    """A run file could not be used (malformed, wrong format, duplicate)."""


# ----------------------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------------------


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _validate_run(run: Any) -> Optional[str]:
    """
    Check one decoded run file.

    :param run: The decoded JSON.
    :return: ``None`` if the run is usable, otherwise what is wrong with it.
    """
    if not isinstance(run, dict):
        return "not a JSON object"
    if run.get("format") != RUN_FORMAT:
        return f"format {run.get('format')!r}, expected {RUN_FORMAT!r}"
    for key in ("experiment", "env", "method"):
        if not isinstance(run.get(key), str) or not run[key]:
            return f"missing or non-string {key!r}"
    if run.get("demos") is not None and not isinstance(run["demos"], str):
        return "'demos' must be a string or null"
    if not isinstance(run.get("seed"), int) or isinstance(run.get("seed"), bool):
        return "missing or non-integer 'seed'"
    curve = run.get("curve")
    if not isinstance(curve, list) or not curve:
        return "missing or empty 'curve'"
    for point in curve:
        if not isinstance(point, dict) or not _finite_number(point.get("timesteps")) or not _finite_number(point.get("mean")):
            return "a curve point lacks a finite 'timesteps' or 'mean'"
        if not isinstance(point.get("returns", []), list):
            return "a curve point's 'returns' is not a list"
    for key in METRICS:
        # the two scores can be recomputed from the curve, but if present they must be numbers
        if key in run and not _finite_number(run[key]):
            return f"{key!r} is {run[key]!r}, not a finite number"
    demo_return = run.get("demo_return")
    if demo_return is not None and not (isinstance(demo_return, dict) and _finite_number(demo_return.get("mean"))):
        return "'demo_return' must be null or an object with a finite 'mean'"
    agreement = run.get("agreement_after_imitation")
    if agreement is not None and not (_finite_number(agreement) and 0.0 <= agreement <= 1.0):
        return f"'agreement_after_imitation' is {agreement!r}, not a share in [0, 1]"
    spec = run.get("spec")
    if isinstance(spec, dict) and "loss" in spec:
        loss = spec["loss"]
        version = loss.get("version") if isinstance(loss, dict) else None
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            return f"spec['loss'] is {loss!r}: expected an object with an integer 'version' of at least 1"
    return None


def load_runs(root: str) -> List[Dict[str, Any]]:
    """
    Load every run file under a results folder.

    Files are searched under ``<root>/runs`` if that folder exists (where the runner writes them), else under
    ``root``, recursively. A file that cannot be read or decoded, or that fails validation, is skipped with a
    :class:`BenchmarkResultWarning`; other ``harness.*`` files (such as ``summary.json``) are skipped
    silently. A run listed twice (same ``run_id``) keeps the file finished last. ``final_return`` and
    ``mean_curve_return`` are filled in from the curve when absent, ``demos`` defaults to ``None`` and the path of
    the file is added as ``_path``.

    :param root: The results folder, e.g. ``benchmarks/results/paper``.
    :return: The runs, sorted by ``(experiment, env, demos, method, seed)``.
    """
    search = os.path.join(root, "runs") if os.path.isdir(os.path.join(root, "runs")) else root
    if not os.path.isdir(search):
        warnings.warn(f"results folder {root!r} does not exist: no runs loaded", BenchmarkResultWarning)
        return []
    by_id: Dict[str, Dict[str, Any]] = {}
    for path in sorted(glob.glob(os.path.join(search, "**", "*.json"), recursive=True)):
        try:
            with open(path, encoding="utf-8") as file:
                run = json.load(file)
        except (OSError, UnicodeDecodeError, ValueError) as error:
            warnings.warn(f"skipping {path}: cannot be read as JSON ({error})", BenchmarkResultWarning)
            continue
        problem = _validate_run(run)
        if problem is not None:
            fmt = run.get("format") if isinstance(run, dict) else None
            if not (isinstance(fmt, str) and fmt.startswith("harness.") and not fmt.startswith("harness.run")):
                warnings.warn(f"skipping {path}: {problem}", BenchmarkResultWarning)
            continue
        run.setdefault("demos", None)
        means = np.array([point["mean"] for point in run["curve"]], dtype=np.float64)
        run.setdefault("final_return", float(means[-1]))
        run.setdefault("mean_curve_return", float(means.mean()))
        run["_path"] = path
        run_id = str(run.get("run_id") or f"{run['experiment']}/{run['env']}/{run['demos']}/{run['method']}/seed{run['seed']}")
        if run_id in by_id:
            older, newer = sorted((by_id[run_id], run), key=lambda r: str(r.get("finished_at", "")))
            warnings.warn(
                f"run {run_id} found twice: keeping {newer['_path']}, ignoring {older['_path']}", BenchmarkResultWarning
            )
            run = newer
        by_id[run_id] = run
    return sorted(by_id.values(), key=lambda r: (*_sortable(cell_key(r)), r["seed"]))


# ----------------------------------------------------------------------------------------------------------------
# Names and grouping
# ----------------------------------------------------------------------------------------------------------------


def cell_key(run: Mapping[str, Any]) -> Key:
    """
    :param run: A run.
    :return: Its cell, ``(experiment, env, demos, method)``.
    """
    return run["experiment"], run["env"], run.get("demos"), run["method"]


def method_sort_key(method: str) -> Tuple[int, str]:
    """
    :param method: A method name.
    :return: Sort key putting the paper's methods in :data:`METHOD_ORDER` and any other after them.
    """
    return (METHOD_ORDER.index(method), "") if method in METHOD_ORDER else (len(METHOD_ORDER), method)


def _sortable(key: Sequence[Any]) -> Tuple[Any, ...]:
    """Sort key of a cell or group: experiments in the paper's order, tiers high to low, no demos last."""
    experiment, env = key[0], key[1]
    rank = EXPERIMENT_ORDER.index(experiment) if experiment in EXPERIMENT_ORDER else len(EXPERIMENT_ORDER)
    out: List[Any] = [(rank, experiment), env]
    if len(key) > 2:
        demos = key[2]
        base, _, tier = (demos or "").rpartition("-")
        out.append((demos is None, base, TIER_ORDER.index(tier)) if tier in TIER_ORDER else (demos is None, demos or "", -1))
    if len(key) > 3:
        out.append(method_sort_key(key[3]))
    return tuple(out)


def short_name(method: str) -> str:
    """
    :param method: A method name, or :data:`DEMONSTRATOR`.
    :return: The short name used in claim sentences.
    """
    return SHORT_NAMES.get(method, method)


def tier_name(demos: Optional[str]) -> str:
    """
    :param demos: A dataset name such as ``"lunarlander-high"``, or ``None``.
    :return: ``"high demos"``, or ``"<dataset> demos"`` for other names, or ``"no demos"``.
    """
    if demos is None:
        return "no demos"
    tier = demos.rsplit("-", 1)[-1]
    return f"{tier} demos" if tier in TIER_ORDER else f"{demos} demos"


def group_keys(runs: Iterable[Mapping[str, Any]]) -> List[GroupKey]:
    """
    The ``(experiment, env, demos)`` groups of a set of runs.

    Runs without demonstrations join every demonstration group of their experiment and env, so they form a group
    of their own only where that experiment and env have no demonstration runs at all.

    :param runs: Runs.
    :return: The groups, sorted.
    """
    with_demos = {(r["experiment"], r["env"], r["demos"]) for r in runs if r.get("demos") is not None}
    envs_with_demos = {(exp, env) for exp, env, _ in with_demos}
    without = {(r["experiment"], r["env"], None) for r in runs if r.get("demos") is None}
    keys = with_demos | {key for key in without if key[:2] not in envs_with_demos}
    return sorted(keys, key=_sortable)


def group_runs(runs: Iterable[Mapping[str, Any]], group: GroupKey) -> Dict[str, List[Mapping[str, Any]]]:
    """
    The runs of one group by method (with the experiment's and env's demonstration-free runs).

    :param runs: Runs.
    :param group: ``(experiment, env, demos)``.
    :return: Method name to its runs, methods in :func:`method_sort_key` order, runs by seed.
    """
    experiment, env, demos = group
    by_method: Dict[str, List[Mapping[str, Any]]] = defaultdict(list)
    for run in runs:
        if run["experiment"] == experiment and run["env"] == env and run.get("demos") in (demos, None):
            by_method[run["method"]].append(run)
    return {m: sorted(by_method[m], key=lambda r: r["seed"]) for m in sorted(by_method, key=method_sort_key)}


# ----------------------------------------------------------------------------------------------------------------
# Loss versions
# ----------------------------------------------------------------------------------------------------------------


def loss_version(run: Mapping[str, Any]) -> Optional[int]:
    """
    The version of ForgER's loss a run was trained with.

    Runs of the current code record it in ``spec["loss"]["version"]``; ForgER-family runs without that record were
    made with the earlier loss (version 1: importance weights of the mixture, margin loss averaged over the
    demonstration items, unscaled rewards).

    :param run: A run.
    :return: The recorded version; 1 for a ForgER-family run that records none; ``None`` for methods that do not
        train with ForgER's loss (BC, SQIL, GAIL, DQN).
    """
    spec = run.get("spec")
    loss = spec.get("loss") if isinstance(spec, dict) else None
    if isinstance(loss, dict) and isinstance(loss.get("version"), int):
        return int(loss["version"])
    return 1 if run["method"] in FORGER_FAMILY else None


def _setting_text(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, (int, float)):
        return f"{value:g}"
    return str(value)


def loss_label(run: Mapping[str, Any]) -> str:
    """
    :param run: A run.
    :return: ``"v2 (buffer, batch, auto)"`` (the version and its :data:`LOSS_SETTING_NAMES`: importance weights,
        margin normalization, reward scale; then the margin temperature where one is set), ``"v1 (earlier loss)"``,
        or :data:`NO_FORGER_LOSS` for methods that do not train with ForgER's loss.
    """
    version = loss_version(run)
    if version is None:
        return NO_FORGER_LOSS
    if version == 1:
        return "v1 (earlier loss)"
    loss = run["spec"]["loss"]
    texts = [_setting_text(loss[name]) if name in loss else "not recorded" for name in LOSS_SETTING_NAMES]
    # settings recorded only when set (harness.methods.LOSS_SETTINGS_WHEN_SET), by name
    for name in sorted(set(loss) - set(LOSS_SETTING_NAMES) - {"version"}):
        texts.append(f"{name.replace('_', ' ')} {_setting_text(loss[name])}")
    return f"v{version} ({', '.join(texts)})"


def _version_rank(run: Mapping[str, Any]) -> int:
    version = loss_version(run)
    return 0 if version is None else version


def select_cells(
    current: Iterable[Mapping[str, Any]],
    earlier: Iterable[Mapping[str, Any]] = (),
    current_source: str = "current",
    earlier_source: str = "earlier",
) -> List[Dict[str, Any]]:
    """
    The runs of each cell from one loss version and one folder: a cell never mixes seeds of two losses.

    Per cell (:func:`cell_key`), the runs of the newest loss version (:func:`loss_version`) are kept, from
    ``current`` if it holds runs of that version, else from ``earlier``; so a cell shows the current-loss runs as
    soon as one exists and the earlier-loss runs until then. Methods that do not train with ForgER's loss come from
    ``current`` when it has runs of them. Runs of an older version in the chosen folder are left out with a
    :class:`BenchmarkResultWarning`.

    :param current: Runs of the results folder being reported (``benchmarks/results/paper``).
    :param earlier: Runs kept from the earlier loss (``benchmarks/results/paper-loss1``).
    :param current_source: Name of ``current``'s folder, stored in each of its runs as ``_source``.
    :param earlier_source: Name of ``earlier``'s folder, likewise.
    :return: Copies of the chosen runs with ``_source`` set, sorted like :func:`load_runs`.
    """
    if current_source == earlier_source:
        raise ValueError(f"the two folders need different names, both are {current_source!r}")
    by_cell: Dict[Key, Dict[str, List[Mapping[str, Any]]]] = defaultdict(lambda: {current_source: [], earlier_source: []})
    for source, runs in ((current_source, current), (earlier_source, earlier)):
        for run in runs:
            by_cell[cell_key(run)][source].append(run)
    chosen: List[Dict[str, Any]] = []
    for key, sources in by_cell.items():
        newest = max(_version_rank(run) for runs in sources.values() for run in runs)
        source = current_source if any(_version_rank(r) == newest for r in sources[current_source]) else earlier_source
        kept = [run for run in sources[source] if _version_rank(run) == newest]
        left_out = len(sources[source]) - len(kept)
        if left_out:
            warnings.warn(
                f"cell {'/'.join(str(part) for part in key)}: {left_out} run(s) of an older loss in {source!r} left out, "
                f"the cell keeps its {len(kept)} run(s) of loss version {newest}",
                BenchmarkResultWarning,
            )
        chosen += [{**run, "_source": source} for run in kept]
    return sorted(chosen, key=lambda r: (*_sortable(cell_key(r)), r["seed"]))


# ----------------------------------------------------------------------------------------------------------------
# Statistics
# ----------------------------------------------------------------------------------------------------------------


def _trim_mean_25(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """
    scipy's ``trim_mean(values, 0.25, axis)`` in numpy: sort, drop ``int(0.25 * n)`` values at each end, average.

    :param values: Scores.
    :param axis: Axis to trim along.
    :return: The trimmed means.
    """
    values = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    n = values.shape[axis]
    cut = int(0.25 * n)  # rounded down, as in scipy: n=5 drops one value at each end, n=3 none
    return np.take(values, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def iqm(values: Iterable[float]) -> float:
    """
    Interquartile mean, as rliable's ``aggregate_iqm``: ``scipy.stats.trim_mean(values, 0.25)`` over all values.

    :param values: Scores (any shape; flattened).
    :return: The mean of the values left after removing ``int(0.25 * n)`` of the lowest and of the highest; NaN
        for no values.
    """
    flat = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64).ravel()
    return float(_trim_mean_25(flat)) if flat.size else math.nan


class Interval(NamedTuple):
    """A point estimate with its confidence interval."""

    point: float
    low: float
    high: float


@functools.lru_cache(maxsize=1)
def _rliable() -> Optional[Tuple[Any, Any]]:
    """
    :return: ``(rliable.library, rliable.metrics)``, or ``None`` if rliable cannot be imported.
    """
    try:
        from rliable import library, metrics
    except Exception as error:  # not only ImportError: arch, which rliable imports, fails on some pandas versions
        warnings.warn(
            f"rliable unavailable ({type(error).__name__}: {error}); using the numpy bootstrap", BenchmarkResultWarning
        )
        return None
    return library, metrics


def bootstrap_backend(backend: str = "auto") -> str:
    """
    :param backend: ``"auto"``, ``"rliable"`` or ``"numpy"``.
    :return: The backend :func:`interval_estimate` will use: ``"rliable"`` if asked for (or ``"auto"``) and
        importable, else ``"numpy"``.
    """
    if backend not in ("auto", "rliable", "numpy"):
        raise ValueError(f"backend must be 'auto', 'rliable' or 'numpy', not {backend!r}")
    if backend == "numpy":
        return "numpy"
    if _rliable() is None:
        if backend == "rliable":
            raise ImportError("rliable was asked for but cannot be imported (pip install 'sb3-forger[bench]')")
        return "numpy"
    return "rliable"


def _percentile_bootstrap_numpy(
    scores: np.ndarray, statistic: Any, reps: int, seed: int, confidence: float
) -> Tuple[np.ndarray, np.ndarray]:
    """
    Percentile bootstrap over runs, vectorised: all ``reps`` resamples are drawn as one ``(reps, n)`` index array.

    :param scores: ``(n_runs, ...)`` scores.
    :param statistic: Function reducing axis 1 of a ``(reps, n_runs, ...)`` array.
    :param reps: Number of resamples.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the interval.
    :return: Lower and upper bounds (``np.percentile``'s linear interpolation, as arch's percentile method).
    """
    n = scores.shape[0]
    indices = np.random.default_rng(seed).integers(0, n, size=(reps, n))
    estimates = statistic(scores[indices])
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(estimates, [100.0 * alpha, 100.0 * (1.0 - alpha)], axis=0)
    return low, high


def interval_estimate(
    scores: Iterable[float],
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
    backend: str = "auto",
) -> Interval:
    """
    IQM of per-seed scores with a percentile bootstrap confidence interval over seeds.

    With rliable this is ``get_interval_estimates({"x": scores[:, None]}, lambda s: [aggregate_iqm(s)],
    method="percentile")``: ``reps`` resamples of the runs with replacement, the IQM of each, and the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` percentiles of those IQMs. The numpy fallback draws the
    same kind of resamples (from its own generator, so its bounds agree with rliable's up to Monte Carlo error).
    rliable resamples with numpy's global generator (its ``random_state`` argument does not reach the resampling);
    that generator is seeded with ``seed`` for the call and restored after, so results are reproducible and the
    caller's random state is untouched. One score gives the point as both bounds, no scores give NaN.

    :param scores: One score per seed.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the interval.
    :param backend: ``"auto"`` (rliable if importable), ``"rliable"`` or ``"numpy"``.
    :return: ``Interval(point, low, high)``.
    """
    values = np.asarray(list(scores) if not isinstance(scores, np.ndarray) else scores, dtype=np.float64).ravel()
    if values.size == 0:
        return Interval(math.nan, math.nan, math.nan)
    point = iqm(values)
    if values.size == 1 or np.all(values == values[0]):
        # every resample is the same multiset: the interval is the point (and the bootstrap would only cost time)
        return Interval(point, point, point)
    if bootstrap_backend(backend) == "rliable":
        library, metrics = _rliable()  # type: ignore[misc]
        state = np.random.get_state()
        np.random.seed(seed)
        try:
            _, intervals = library.get_interval_estimates(
                {"x": values[:, None]},
                lambda s: np.array([metrics.aggregate_iqm(s)]),
                method="percentile",
                reps=reps,
                confidence_interval_size=confidence,
            )
        finally:
            np.random.set_state(state)
        low, high = (float(v) for v in np.asarray(intervals["x"]).ravel()[:2])
    else:
        low, high = (
            float(v) for v in _percentile_bootstrap_numpy(values, lambda x: _trim_mean_25(x, axis=1), reps, seed, confidence)
        )
    return Interval(point, low, high)


def align_curves(curves: Sequence[Sequence[Mapping[str, Any]]]) -> Tuple[np.ndarray, np.ndarray]:
    """
    Put the learning curves of several seeds on one evaluation grid.

    Seeds are evaluated every fixed number of steps, so their timesteps normally match and are kept as they are.
    Otherwise the timesteps all seeds share are used if there are at least two of them, else every curve is cut to
    the shortest one and point ``i`` is placed at the mean timestep of the seeds' ``i``-th points.

    :param curves: Per seed, its ``curve`` (list of ``{"timesteps", "mean"}``).
    :return: ``timesteps`` of shape ``(T,)`` and ``values`` (mean returns) of shape ``(n_seeds, T)``.
    """
    if not curves:
        return np.zeros(0), np.zeros((0, 0))
    steps = [np.array([p["timesteps"] for p in c], dtype=np.float64) for c in curves]
    means = [np.array([p["mean"] for p in c], dtype=np.float64) for c in curves]
    if all(len(s) == len(steps[0]) and np.array_equal(s, steps[0]) for s in steps):
        return steps[0], np.stack(means)
    common = functools.reduce(np.intersect1d, steps)
    if len(common) >= 2:
        # the first point of each curve at each shared timestep (np.unique returns first occurrences)
        rows = []
        for s, m in zip(steps, means):
            unique, first = np.unique(s, return_index=True)
            rows.append(m[first[np.searchsorted(unique, common)]])
        return common, np.stack(rows)
    length = min(len(s) for s in steps)
    return np.mean([s[:length] for s in steps], axis=0), np.stack([m[:length] for m in means])


def aggregate_curve(
    runs: Sequence[Mapping[str, Any]],
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
) -> Dict[str, Any]:
    """
    Mean learning curve over seeds with a percentile bootstrap interval of the mean at every evaluation point.

    The resamples of seeds are shared by all points (one ``(reps, n_seeds)`` index array), so the band is that of
    whole curves. With one seed the band is the line itself.

    :param runs: The runs (seeds) of one cell.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the band.
    :return: ``timesteps``, ``mean``, ``ci_low``, ``ci_high`` (lists) and ``n_seeds``.
    """
    timesteps, values = align_curves([r["curve"] for r in runs])
    mean = values.mean(axis=0) if values.size else np.zeros(0)
    if len(runs) > 1 and values.size:
        low, high = _percentile_bootstrap_numpy(values, lambda x: x.mean(axis=1), reps, seed, confidence)
    else:
        low, high = mean, mean
    return {
        "timesteps": [int(t) if float(t).is_integer() else float(t) for t in timesteps],
        "mean": [float(v) for v in mean],
        "ci_low": [float(v) for v in low],
        "ci_high": [float(v) for v in high],
        "n_seeds": len(runs),
    }


# ----------------------------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------------------------


def _label(runs: Sequence[Mapping[str, Any]]) -> str:
    labels = sorted({str(r.get("method_label") or r["method"]) for r in runs})
    return " / ".join(labels)


def _demo_return(runs: Sequence[Mapping[str, Any]]) -> Optional[Dict[str, Any]]:
    """The demonstrations' return of a cell: the runs' ``demo_return`` (identical for one dataset; averaged if not)."""
    found = [r["demo_return"] for r in runs if r.get("demo_return")]
    if not found:
        return None
    means = np.array([d["mean"] for d in found], dtype=np.float64)
    if np.ptp(means) > 1e-9 * max(1.0, float(np.abs(means).max())):
        warnings.warn(
            f"runs of one dataset report different demonstration returns {sorted(set(means))}; using their mean",
            BenchmarkResultWarning,
        )
    stds = [d.get("std") for d in found if _finite_number(d.get("std"))]
    episodes = [d.get("n_episodes") for d in found if isinstance(d.get("n_episodes"), int)]
    return {
        "mean": float(means.mean()),
        "std": float(np.mean(stds)) if stds else None,
        "n_episodes": episodes[0] if episodes else None,
    }


def _agreement(runs: Sequence[Mapping[str, Any]]) -> Tuple[Optional[float], int]:
    """The mean ``agreement_after_imitation`` over the seeds that measured it, and how many did."""
    found = [float(r["agreement_after_imitation"]) for r in runs if r.get("agreement_after_imitation") is not None]
    return (float(np.mean(found)) if found else None), len(found)


def _loss_of_cell(runs: Sequence[Mapping[str, Any]]) -> Tuple[Optional[int], str]:
    """The loss version of a cell's runs (``None`` if none or several) and their labels joined."""
    versions = {loss_version(r) for r in runs}
    return (versions.pop() if len(versions) == 1 else None), " / ".join(sorted({loss_label(r) for r in runs}))


def cell_table(
    runs: Iterable[Mapping[str, Any]],
    metric: str = "final_return",
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
    backend: str = "auto",
) -> List[Dict[str, Any]]:
    """
    One row per cell: IQM of ``metric`` over its seeds with a bootstrap confidence interval.

    :param runs: Runs (from :func:`load_runs`).
    :param metric: ``"final_return"`` or ``"mean_curve_return"``.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling (the same for every cell, so a cell's interval does not depend on the
        others).
    :param confidence: Coverage of the interval.
    :param backend: See :func:`interval_estimate`.
    :return: Rows with ``experiment``, ``env``, ``demos``, ``method``, ``label``, ``metric``, ``n_seeds``,
        ``seeds``, ``scores`` (per seed, in seed order), ``iqm``, ``ci_low``, ``ci_high``, ``offline``,
        ``demo_return`` (``{"mean", "std", "n_episodes"}`` or ``None``), ``loss_version`` and ``loss`` (see
        :func:`loss_version` and :func:`loss_label`), ``source`` (the runs' ``_source`` folder names joined, set by
        :func:`select_cells`, else ``None``), ``agreement`` (mean ``agreement_after_imitation`` over the seeds that
        measured it, else ``None``), ``agreement_seeds`` (how many did) and ``first_return`` (mean over seeds of the
        curve's first point: after the imitating phase for the ForgER family), sorted by cell.
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, not {metric!r}")
    cells: Dict[Key, List[Mapping[str, Any]]] = defaultdict(list)
    for run in runs:
        cells[cell_key(run)].append(run)
    rows = []
    for key in sorted(cells, key=_sortable):
        cell = sorted(cells[key], key=lambda r: r["seed"])
        scores = [float(r[metric]) for r in cell]
        estimate = interval_estimate(scores, reps=reps, seed=seed, confidence=confidence, backend=backend)
        experiment, env, demos, method = key
        version, label = _loss_of_cell(cell)
        agreement, agreement_seeds = _agreement(cell)
        rows.append(
            {
                "experiment": experiment,
                "env": env,
                "demos": demos,
                "method": method,
                "label": _label(cell),
                "metric": metric,
                "n_seeds": len(cell),
                "seeds": [r["seed"] for r in cell],
                "scores": scores,
                "iqm": estimate.point,
                "ci_low": estimate.low,
                "ci_high": estimate.high,
                "offline": any(bool(r.get("offline")) for r in cell),
                "demo_return": _demo_return(cell),
                "loss_version": version,
                "loss": label,
                "source": " / ".join(sorted({str(r["_source"]) for r in cell if r.get("_source")})) or None,
                "agreement": agreement,
                "agreement_seeds": agreement_seeds,
                "first_return": float(np.mean([r["curve"][0]["mean"] for r in cell])),
            }
        )
    return rows


def _fmt(value: Optional[float]) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.1f}"


def format_interval(row: Mapping[str, Any]) -> str:
    """
    :param row: A :func:`cell_table` row.
    :return: ``"182.3 [150.1, 201.0]"``, or ``"182.3 (1 seed, no CI)"``.
    """
    if row["n_seeds"] < 2:
        return f"{_fmt(row['iqm'])} (1 seed, no CI)"
    return f"{_fmt(row['iqm'])} [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}]"


def group_title(group: GroupKey) -> str:
    """
    :param group: ``(experiment, env, demos)``.
    :return: ``"LunarLander-v2, high demos"``.
    """
    return f"{group[1]}, {tier_name(group[2])}"


def _rows_by_key(rows: Iterable[Mapping[str, Any]]) -> Dict[Key, Mapping[str, Any]]:
    return {(r["experiment"], r["env"], r["demos"], r["method"]): r for r in rows}


def _lookup(rows: Mapping[Key, Mapping[str, Any]], group: GroupKey, method: str) -> Optional[Mapping[str, Any]]:
    """A method's row in a group: its own cell, else its demonstration-free cell of the same experiment and env."""
    return rows.get((*group, method)) or rows.get((group[0], group[1], None, method))


def markdown_group_table(group: GroupKey, tables: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """
    Markdown table of one group: methods as rows; seeds, final return and mean-over-curve IQMs with 95% CIs, and
    the loss the cell was run with (:func:`loss_label`).

    :param group: ``(experiment, env, demos)``.
    :param tables: :func:`cell_table` rows by metric (both :data:`METRICS`).
    :return: The table, followed by a line on the demonstrations' return when known.
    """
    final, curve = _rows_by_key(tables["final_return"]), _rows_by_key(tables["mean_curve_return"])
    methods = sorted({m for (e, v, d, m) in final if (e, v) == group[:2] and d in (group[2], None)}, key=method_sort_key)
    lines = [
        "| method | seeds | final return IQM [95% CI] | mean-over-curve IQM [95% CI] | loss |",
        "|---|---:|---|---|---|",
    ]
    demo_return = None
    for method in methods:
        row_final, row_curve = _lookup(final, group, method), _lookup(curve, group, method)
        assert row_final is not None and row_curve is not None
        note = " (no demos)" if row_final["demos"] is None and group[2] is not None else ""
        note += " (offline)" if row_final["offline"] else ""
        lines.append(
            f"| {row_final['label']} (`{method}`){note} | {row_final['n_seeds']} | {format_interval(row_final)} | "
            f"{format_interval(row_curve)} | {row_final['loss']} |"
        )
        demo_return = demo_return or row_final["demo_return"]
    if demo_return is not None:
        extra = f" ± {_fmt(demo_return['std'])}" if demo_return.get("std") is not None else ""
        episodes = f" over {demo_return['n_episodes']} episodes" if demo_return.get("n_episodes") else ""
        lines.append("")
        lines.append(f"Demonstrations (`{group[2]}`): mean return {_fmt(demo_return['mean'])}{extra}{episodes}.")
    return "\n".join(lines)


def markdown_tables(tables: Mapping[str, Sequence[Mapping[str, Any]]], heading_level: int = 2) -> Dict[str, str]:
    """
    Markdown tables per experiment: one table per ``(experiment, env, demos)`` group.

    :param tables: :func:`cell_table` rows by metric (both :data:`METRICS`).
    :param heading_level: Markdown level of each group's heading.
    :return: Experiment name to its markdown (group headings and tables), in the paper's order.
    """
    rows = list(tables["final_return"])
    out: Dict[str, List[str]] = defaultdict(list)
    for group in group_keys(rows):
        out[group[0]].append(f"{'#' * heading_level} {group_title(group)}\n\n{markdown_group_table(group, tables)}\n")
    return {experiment: "\n".join(parts) for experiment, parts in out.items()}


# ----------------------------------------------------------------------------------------------------------------
# Claims
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ClaimRule:
    """
    "``a`` beats ``b`` on ``metric``", to be checked in every group of an experiment.

    :param a: Method expected to be better.
    :param b: Method expected to be worse, or :data:`DEMONSTRATOR` (the demonstrations' mean return).
    :param metric: Score compared, one of :data:`METRICS`.
    :param meaning: What the claim says about the method, in words.
    """

    a: str
    b: str
    metric: str
    meaning: str


@dataclasses.dataclass(frozen=True)
class Claim:
    """
    A :class:`ClaimRule` in one group.

    :param experiment: Experiment.
    :param env: Environment id.
    :param demos: Dataset name (``None`` for a group without demonstrations).
    :param rule: The rule.
    """

    experiment: str
    env: str
    demos: Optional[str]
    rule: ClaimRule


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    """
    The verdict on one claim.

    :param claim: The claim.
    :param status: ``"held"``, ``"reversed"``, ``"overlap"`` (not resolved), ``"too_few_seeds"`` or ``"not_run"``.
    :param sentence: One sentence with the numbers and seed counts.
    :param a: ``a``'s :func:`cell_table` row, if it has runs.
    :param b: ``b``'s row, if it has runs (``None`` for the demonstrator).
    :param constant: The demonstrator's mean return, for claims against it.
    """

    claim: Claim
    status: str
    sentence: str
    a: Optional[Mapping[str, Any]] = None
    b: Optional[Mapping[str, Any]] = None
    constant: Optional[float] = None

    def to_dict(self) -> Dict[str, Any]:
        """
        :return: JSON-friendly form (cells as ``{method, demos, n_seeds, iqm, ci_low, ci_high, loss}``).
        """

        def cell(row: Optional[Mapping[str, Any]]) -> Optional[Dict[str, Any]]:
            keys = ("method", "demos", "n_seeds", "iqm", "ci_low", "ci_high")
            return None if row is None else {**{k: row[k] for k in keys}, "loss": row.get("loss")}

        return {
            "experiment": self.claim.experiment,
            "env": self.claim.env,
            "demos": self.claim.demos,
            "a": self.claim.rule.a,
            "b": self.claim.rule.b,
            "metric": self.claim.rule.metric,
            "meaning": self.claim.rule.meaning,
            "status": self.status,
            "sentence": self.sentence,
            "a_cell": cell(self.a),
            "b_cell": cell(self.b),
            "constant": self.constant,
        }


_FINAL, _CURVE = "final_return", "mean_curve_return"

#: The paper's claims per experiment, checked in each of its groups (each tier; each env; each env and demos).
CLAIM_RULES: Dict[str, Tuple[ClaimRule, ...]] = {
    "tiers": (
        ClaimRule("forger", "dqfd", _FINAL, "forgetting the demonstrations beats keeping them as DQfD does"),
        ClaimRule("forger", "constant-0.5", _FINAL, "forgetting beats a fixed demo share"),
        ClaimRule("forger", "forget-at-once", _FINAL, "forgetting gradually beats forgetting at once"),
        ClaimRule("forger", DEMONSTRATOR, _FINAL, "ForgER outgrows its demonstrations"),
        ClaimRule("forger", "dqn", _CURVE, "demonstrations make learning faster than DQN from scratch"),
        ClaimRule("forger", "bc", _FINAL, "ForgER beats behavioural cloning"),
        ClaimRule("forger", "sqil", _FINAL, "ForgER beats SQIL"),
    ),
    "discretization": (
        ClaimRule("forger", "dqfd", _FINAL, "forgetting beats DQfD on a discretized action space"),
        ClaimRule("forger", "constant-0.1", _FINAL, "forgetting beats a small fixed demo share"),
        ClaimRule("forger", "bc", _FINAL, "ForgER beats behavioural cloning"),
        ClaimRule("forger", "gail", _FINAL, "ForgER beats GAIL"),
    ),
    "classic": (
        ClaimRule("forger", "dqfd", _FINAL, "forgetting beats DQfD"),
        ClaimRule("forger", "dqn", _CURVE, "demonstrations make learning faster than DQN from scratch"),
    ),
}

#: The paper grid's groups, so that claims of groups without any run yet are listed as "not run yet".
PAPER_GROUPS: Dict[str, Tuple[Tuple[str, Optional[str]], ...]] = {
    "tiers": tuple(("LunarLander-v2", f"lunarlander-{tier}") for tier in ("high", "medium", "low")),
    "discretization": (
        ("sb3_forger/LunarLanderContinuousDiscretized-v0", "lunarlandercontinuous-high"),
        ("sb3_forger/CarRacingDiscretized-v0", "carracing-high"),
    ),
    "classic": tuple(
        (env, f"{env.split('-')[0].lower()}-{tier}")
        for env in ("CartPole-v1", "MountainCar-v0", "Acrobot-v1")
        for tier in ("high", "low")
    ),
}


def _claim_groups(runs: Iterable[Mapping[str, Any]]) -> List[GroupKey]:
    """The groups of :data:`PAPER_GROUPS` and the demonstration groups of those experiments found in ``runs``."""
    groups = {(exp, env, demos) for exp, pairs in PAPER_GROUPS.items() for env, demos in pairs}
    groups |= {g for g in group_keys(list(runs)) if g[0] in CLAIM_RULES and g[2] is not None}
    return sorted(groups, key=_sortable)


def paper_claims(runs: Iterable[Mapping[str, Any]] = ()) -> List[Claim]:
    """
    The claims of :data:`CLAIM_RULES` in every group of :data:`PAPER_GROUPS` and every demonstration group of those
    experiments found in ``runs`` (so runs on, say, another env version are checked too).

    :param runs: Runs.
    :return: The claims, by group then rule order.
    """
    return [Claim(*group, rule) for group in _claim_groups(runs) for rule in CLAIM_RULES[group[0]]]


def _describe(row: Mapping[str, Any], first: bool) -> str:
    seeds = f"{row['n_seeds']} seed{'s' if row['n_seeds'] != 1 else ''}"
    # a claim may set a cell of the earlier loss against one of the current loss while the grid is rerun: say so
    version = row.get("loss_version")
    seeds += f", earlier loss v{version}" if version is not None and version < CURRENT_LOSS_VERSION else ""
    if row["n_seeds"] < 2:
        return f"{'IQM ' if first else ''}{_fmt(row['iqm'])}, {seeds}"
    return f"{'IQM ' if first else ''}{_fmt(row['iqm'])} [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}], {seeds}"


MIN_SEEDS_TO_DECIDE = 3
"""Fewest seeds per side for a claim to be decided: with one or two seeds a bootstrap interval says little."""


def _verdict(a_low: float, a_high: float, b_low: float, b_high: float) -> str:
    if a_low > b_high:
        return "held"
    if a_high < b_low:
        return "reversed"
    return "overlap"


_STATUS_TEXT = {
    "held": "held",
    "reversed": "reversed",
    "overlap": "not resolved (intervals overlap)",
    "too_few_seeds": f"not decided (fewer than {MIN_SEEDS_TO_DECIDE} seeds)",
    "not_run": "not run yet",
}


def evaluate_claim(claim: Claim, tables: Mapping[str, Sequence[Mapping[str, Any]]]) -> ClaimResult:
    """
    Decide one claim on the aggregated results (rule in the module docstring).

    :param claim: The claim.
    :param tables: :func:`cell_table` rows by metric (at least the claim's metric).
    :return: The verdict and its sentence.
    """
    rule = claim.rule
    group = (claim.experiment, claim.env, claim.demos)
    rows = _rows_by_key(tables[rule.metric])
    prefix = f"{group_title(group)} ({METRIC_NAMES[rule.metric]}; {rule.meaning}): {short_name(rule.a)}"
    row_a = _lookup(rows, group, rule.a)
    constant: Optional[float] = None
    row_b: Optional[Mapping[str, Any]] = None
    if rule.b == DEMONSTRATOR:
        demo_rows = [r for (e, v, d, _), r in rows.items() if (e, v, d) == group and r["demo_return"] is not None]
        constant = demo_rows[0]["demo_return"]["mean"] if demo_rows else None
    else:
        row_b = _lookup(rows, group, rule.b)
    missing = [short_name(m) for m, row in ((rule.a, row_a), (rule.b, row_b)) if m != DEMONSTRATOR and row is None]
    if missing or row_a is None or (rule.b == DEMONSTRATOR and constant is None):
        why = f"no runs of {' and '.join(missing)}" if missing else "no run of this group reports the demonstrations' return"
        sentence = f"{prefix} beats {short_name(rule.b)}: not run yet ({why})."
        return ClaimResult(claim, "not_run", sentence, row_a, row_b, constant)
    if row_b is not None:
        status = _verdict(row_a["ci_low"], row_a["ci_high"], row_b["ci_low"], row_b["ci_high"])
        other = f"{short_name(rule.b)} ({_describe(row_b, False)})"
        fewest_seeds = min(row_a["n_seeds"], row_b["n_seeds"])
        higher = row_a["iqm"] > row_b["iqm"]
    else:
        assert constant is not None
        status = _verdict(row_a["ci_low"], row_a["ci_high"], constant, constant)
        other = f"{short_name(rule.b)} (mean demonstration return {_fmt(constant)})"
        fewest_seeds = row_a["n_seeds"]
        higher = row_a["iqm"] > constant
    caveat = ""
    if fewest_seeds < MIN_SEEDS_TO_DECIDE:
        status = "too_few_seeds"
        caveat = f"; the point estimate of {short_name(rule.a)} is {'higher' if higher else 'not higher'}"
    sentence = f"{prefix} ({_describe(row_a, True)}) beats {other}: {_STATUS_TEXT[status]}{caveat}."
    return ClaimResult(claim, status, sentence, row_a, row_b, constant)


def evaluate_claims(
    tables: Mapping[str, Sequence[Mapping[str, Any]]], claim_list: Optional[Sequence[Claim]] = None
) -> List[ClaimResult]:
    """
    :param tables: :func:`cell_table` rows by metric (both :data:`METRICS`).
    :param claim_list: Claims to decide (default: :func:`paper_claims` of the tables' cells).
    :return: One :class:`ClaimResult` per claim.
    """
    if claim_list is None:
        claim_list = paper_claims(tables["final_return"])
    return [evaluate_claim(claim, tables) for claim in claim_list]


def claims(
    runs: Iterable[Mapping[str, Any]], reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED, backend: str = "auto"
) -> List[ClaimResult]:
    """
    The paper's claims (:func:`paper_claims`) decided on a set of runs.

    :param runs: Runs.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param backend: See :func:`interval_estimate`.
    :return: One :class:`ClaimResult` per claim.
    """
    runs = list(runs)
    tables = {metric: cell_table(runs, metric, reps=reps, seed=seed, backend=backend) for metric in METRICS}
    return evaluate_claims(tables, paper_claims(runs))


# ----------------------------------------------------------------------------------------------------------------
# The imitating phase
# ----------------------------------------------------------------------------------------------------------------

#: The method whose imitation the ForgER family's imitating phase is set beside.
IMITATION_REFERENCE = "bc"


def _imitation_entry(row: Optional[Mapping[str, Any]], group: GroupKey, method: str) -> Dict[str, Any]:
    if row is None:
        return {
            "experiment": group[0],
            "env": group[1],
            "demos": group[2],
            "method": method,
            "label": SHORT_NAMES.get(method, method),
            "loss": None,
            "n_seeds": 0,
            "agreement": None,
            "agreement_seeds": 0,
            "first_return": None,
        }
    keys = ("experiment", "env", "demos", "method", "label", "loss", "n_seeds", "agreement", "agreement_seeds")
    return {**{k: row[k] for k in keys}, "first_return": row["first_return"]}


def imitation_rows(final_rows: Iterable[Mapping[str, Any]], group: GroupKey) -> List[Dict[str, Any]]:
    """
    The imitating phase of one group: for each ForgER-family method with the group's demonstrations (DQfD
    included), the greedy policy's agreement with the demonstrated actions and its return at the curve's first
    point (after the imitating phase), each a mean over seeds; then BC on the same demonstrations.

    :param final_rows: :func:`cell_table` rows (either metric; ``agreement`` and ``first_return`` are the same).
    :param group: ``(experiment, env, demos)``.
    :return: One entry per method (``method``, ``label``, ``loss``, ``n_seeds``, ``agreement`` (``None``: not
        measured), ``agreement_seeds``, ``first_return``), BC last (with ``n_seeds`` 0 when it has no runs); empty
        for a group without demonstrations or without a ForgER-family cell.
    """
    if group[2] is None:
        return []
    rows = {r["method"]: r for r in final_rows if (r["experiment"], r["env"], r["demos"]) == group}
    family = sorted((m for m in rows if m in FORGER_FAMILY), key=method_sort_key)
    if not family:
        return []
    return [_imitation_entry(rows[m], group, m) for m in family] + [
        _imitation_entry(rows.get(IMITATION_REFERENCE), group, IMITATION_REFERENCE)
    ]


def format_agreement(entry: Mapping[str, Any]) -> str:
    """
    :param entry: An :func:`imitation_rows` entry (or a :func:`cell_table` row).
    :return: ``"72.3%"``, ``"72.3% (3 of 5 seeds)"`` when some seeds did not measure it, ``"not measured"`` (runs
        of the earlier loss, BC runs made before it was recorded) or ``"not run yet"``.
    """
    if entry["n_seeds"] == 0:
        return "not run yet"
    if entry["agreement"] is None:
        return "not measured"
    measured, n = entry["agreement_seeds"], entry["n_seeds"]
    partial = f" ({measured} of {n} seeds)" if measured < n else ""
    return f"{100.0 * entry['agreement']:.1f}%{partial}"


def markdown_imitation_table(entries: Sequence[Mapping[str, Any]]) -> str:
    """
    :param entries: :func:`imitation_rows` of one group.
    :return: Its markdown table (empty string for no entries).
    """
    if not entries:
        return ""
    lines = [
        "| method | loss | seeds | agreement after imitation | greedy return at the first point |",
        "|---|---|---:|---:|---:|",
    ]
    for entry in entries:
        first = "not run yet" if entry["n_seeds"] == 0 else _fmt(entry["first_return"])
        lines.append(
            f"| {entry['label']} (`{entry['method']}`) | {entry['loss'] or NO_FORGER_LOSS} | {entry['n_seeds']} | "
            f"{format_agreement(entry)} | {first} |"
        )
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------------
# The ablation of the loss's two changes
# ----------------------------------------------------------------------------------------------------------------

#: The arms of the ablation: key, name, and the method of the ablation grid (``both`` is the paper grid's ``forger``
#: with the current loss; ``neither`` falls back on the paper grid's ``forger`` runs of the earlier loss).
ABLATION_ARMS: Tuple[Tuple[str, str, str], ...] = (
    ("neither", "neither", "forger-neither-fix"),
    ("imitation", "imitation fix only", "forger-imitation-fix"),
    ("weights", "weights fix only", "forger-weights-fix"),
    ("both", "both", "forger"),
)
#: What the ablation's sentences compare: the change, the arm without it and the arm with it.
ABLATION_CHANGES: Tuple[Tuple[str, str, str], ...] = (
    ("the imitation fix alone", "neither", "imitation"),
    ("the weights fix alone", "neither", "weights"),
    ("the imitation fix on top of the weights fix", "weights", "both"),
    ("the weights fix on top of the imitation fix", "imitation", "both"),
    ("both changes together", "neither", "both"),
)


def _ablation_groups(ablation: Sequence[Mapping[str, Any]]) -> List[GroupKey]:
    groups = {("tiers", env, demos) for env, demos in PAPER_GROUPS["tiers"]}
    groups |= {g for g in group_keys(ablation) if g[0] == "tiers" and g[2] is not None}
    return sorted(groups, key=_sortable)


def ablation_table(
    current: Iterable[Mapping[str, Any]],
    earlier: Iterable[Mapping[str, Any]] = (),
    ablation: Iterable[Mapping[str, Any]] = (),
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
    backend: str = "auto",
    current_source: str = "current",
    earlier_source: str = "earlier",
    ablation_source: str = "ablation",
) -> List[Dict[str, Any]]:
    """
    The ablation of the loss's two changes on the LunarLander tiers, one row per tier and arm (:data:`ABLATION_ARMS`):

    - ``neither``: ``forger-neither-fix`` of the ablation grid when that tier has runs of it, else the paper grid's
      ``forger`` runs of the earlier loss (loss version 1, the same loss);
    - ``imitation`` (reward scale and smooth margin only) and ``weights`` (per-buffer weights and batch margin only):
      the ablation grid's ``forger-imitation-fix`` and ``forger-weights-fix``, each cell's runs of its newest loss;
    - ``both``: the paper grid's ``forger`` with the current loss (:data:`CURRENT_LOSS_VERSION`).

    :param current: Runs of the paper grid's results folder.
    :param earlier: Runs of the earlier loss's folder.
    :param ablation: Runs of the ablation grid's folder.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the interval.
    :param backend: See :func:`interval_estimate`.
    :param current_source: Name of ``current``'s folder, for the rows' ``source``.
    :param earlier_source: Name of ``earlier``'s folder.
    :param ablation_source: Name of ``ablation``'s folder.
    :return: Rows with ``experiment``, ``env``, ``demos``, ``arm``, ``arm_label``, ``method``, ``source`` (folder
        name, ``None`` when not run), ``loss``, ``n_seeds``, ``seeds``, ``scores`` (final returns), ``iqm``,
        ``ci_low``, ``ci_high`` (as :func:`cell_table`), ``mean`` (plain mean of the final returns), ``agreement``
        and ``agreement_seeds``, by tier then arm.
    """
    current, earlier = list(current), list(earlier)
    # an arm's cell keeps its runs of the newest loss only, as the paper grid's cells do
    ablation = select_cells(ablation, current_source=ablation_source)

    def of(runs: Sequence[Mapping[str, Any]], group: GroupKey, method: str) -> List[Mapping[str, Any]]:
        return sorted((r for r in runs if cell_key(r) == (*group, method)), key=lambda r: r["seed"])

    rows = []
    for group in _ablation_groups(ablation):
        for arm, arm_label, method in ABLATION_ARMS:
            source: Optional[str] = ablation_source
            if arm == "both":
                chosen = [r for r in of(current, group, "forger") if loss_version(r) == CURRENT_LOSS_VERSION]
                source = current_source
            else:
                chosen = of(ablation, group, method)
            if arm == "neither" and not chosen:
                # forger-neither-fix is the earlier loss run by the current code: until it has run, the paper grid's
                # runs of the earlier loss stand for it
                chosen = [r for r in of(earlier, group, "forger") if loss_version(r) == 1]
                if chosen:
                    method, source = "forger", earlier_source
            scores = [float(r["final_return"]) for r in chosen]
            estimate = interval_estimate(scores, reps=reps, seed=seed, confidence=confidence, backend=backend)
            agreement, agreement_seeds = _agreement(chosen)
            rows.append(
                {
                    "experiment": group[0],
                    "env": group[1],
                    "demos": group[2],
                    "arm": arm,
                    "arm_label": arm_label,
                    "method": method,
                    "source": source if chosen else None,
                    "loss": _loss_of_cell(chosen)[1] if chosen else None,
                    "n_seeds": len(chosen),
                    "seeds": [r["seed"] for r in chosen],
                    "scores": scores,
                    "iqm": estimate.point,
                    "ci_low": estimate.low,
                    "ci_high": estimate.high,
                    "mean": float(np.mean(scores)) if scores else math.nan,
                    "agreement": agreement,
                    "agreement_seeds": agreement_seeds,
                }
            )
    return rows


def _signed(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:+.1f}"


# ----------------------------------------------------------------------------------------------------------------
# The smooth margin against the hard max
# ----------------------------------------------------------------------------------------------------------------

#: The methods whose runs with the hard max (loss v2, kept in ``benchmarks/results/paper-loss2``) the report sets
#: beside their runs with the smooth margin (loss v3), on the LunarLander tiers.
MARGIN_METHODS = ("forger", "dqfd")


def margin_comparison(
    smooth_rows: Iterable[Mapping[str, Any]],
    hard_runs: Iterable[Mapping[str, Any]],
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
    backend: str = "auto",
) -> List[Dict[str, Any]]:
    """
    Per LunarLander tier and method of :data:`MARGIN_METHODS`, the cell with the hard max beside the cell with the
    smooth margin: what the margin's shape alone did (everything else is the same loss, version 2's).

    :param smooth_rows: :func:`cell_table` rows of ``final_return`` of the paper grid; its loss-v3 cells are used.
    :param hard_runs: Runs made with the hard max; their loss-v2 runs are used.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the interval.
    :param backend: See :func:`interval_estimate`.
    :return: Rows with ``experiment``, ``env``, ``demos``, ``method``, ``hard`` and ``smooth`` (:func:`cell_table`
        rows, ``None`` when not run) and ``comparison`` (the smooth cell against the hard one by the report's rule,
        ``None`` unless both ran).
    """
    # only the cells the table shows: each cell costs a bootstrap
    hard = [r for r in hard_runs if r["experiment"] == "tiers" and r["method"] in MARGIN_METHODS and loss_version(r) == 2]
    hard_rows = _rows_by_key(cell_table(hard, "final_return", reps=reps, seed=seed, confidence=confidence, backend=backend))
    smooth = _rows_by_key(row for row in smooth_rows if row["loss_version"] == CURRENT_LOSS_VERSION)
    rows = []
    for env, demos in PAPER_GROUPS["tiers"]:
        for method in MARGIN_METHODS:
            key = ("tiers", env, demos, method)
            a, b = hard_rows.get(key), smooth.get(key)
            rows.append(
                {
                    "experiment": "tiers",
                    "env": env,
                    "demos": demos,
                    "method": method,
                    "hard": a,
                    "smooth": b,
                    "comparison": _interval_comparison(a, b) if a is not None and b is not None else None,
                }
            )
    return rows


def _interval_comparison(a: Mapping[str, Any], b: Mapping[str, Any]) -> str:
    """``b`` against ``a`` by the report's rule: separate (higher or lower), overlap, or too few seeds to say."""
    if min(a["n_seeds"], b["n_seeds"]) < MIN_SEEDS_TO_DECIDE:
        return f"too few seeds to compare the intervals (fewer than {MIN_SEEDS_TO_DECIDE} on a side)"
    verdict = _verdict(b["ci_low"], b["ci_high"], a["ci_low"], a["ci_high"])
    return {"held": "the intervals separate (higher)", "reversed": "the intervals separate (lower)"}.get(
        verdict, "the intervals overlap"
    )


def ablation_sentences(rows: Sequence[Mapping[str, Any]]) -> List[str]:
    """
    What each change of the loss did in one tier, from its :func:`ablation_table` rows: per
    :data:`ABLATION_CHANGES`, the difference of final-return IQMs (and of means), whether the intervals separate,
    and the agreement after imitation of the two arms.

    :param rows: The four :func:`ablation_table` rows of one tier.
    :return: One sentence per change.
    """
    by_arm = {row["arm"]: row for row in rows}
    missing_arms = sorted({arm for arm, _, _ in ABLATION_ARMS} - set(by_arm))
    if missing_arms:
        raise ValueError(f"ablation rows of one tier lack the arms {missing_arms}: pass all four rows of ablation_table")
    sentences = []
    for what, without, with_ in ABLATION_CHANGES:
        a, b = by_arm[without], by_arm[with_]
        name = f"{what[0].upper()}{what[1:]} ({a['arm_label']} → {b['arm_label']})"
        not_run = [f"*{row['arm_label']}*" for row in (a, b) if row["n_seeds"] == 0]
        if not_run:
            sentences.append(f"{name}: not measured yet ({' and '.join(not_run)} not run yet).")
            continue
        sentences.append(
            f"{name}: final-return IQM {_signed(b['iqm'] - a['iqm'])} ({_fmt(a['iqm'])} → {_fmt(b['iqm'])}; means "
            f"{_fmt(a['mean'])} → {_fmt(b['mean'])}), {_interval_comparison(a, b)}; agreement after imitation "
            f"{format_agreement(a)} → {format_agreement(b)}."
        )
    return sentences


# ----------------------------------------------------------------------------------------------------------------
# The second learner (the ``learners`` grid)
# ----------------------------------------------------------------------------------------------------------------

#: The methods of the second learner's comparison: ForgER on QR-DQN, QR-DQN from scratch, and the same two on DQN
#: (``forger`` and ``dqn`` of the paper grid).
LEARNER_METHODS = ("forger-qrdqn", "qrdqn", "forger", "dqn")
#: What the second learner's sentences compare: (method, against).
LEARNER_COMPARISONS: Tuple[Tuple[str, str], ...] = (("forger-qrdqn", "qrdqn"), ("forger-qrdqn", "forger"), ("forger", "dqn"))


def learner_runs(paper_runs: Iterable[Mapping[str, Any]], learners: Iterable[Mapping[str, Any]]) -> List[Mapping[str, Any]]:
    """
    The runs of the second learner's comparison: the ``learners`` grid's runs, with the paper grid's ``forger`` runs
    of the current loss and its ``dqn`` runs on the same environments and demonstrations.

    :param paper_runs: Runs of the paper grid (as :func:`select_cells` returns them).
    :param learners: Runs of the ``learners`` grid.
    :return: The runs, each of one of :data:`LEARNER_METHODS`.
    """
    learners = select_cells([r for r in learners if r["method"] in LEARNER_METHODS], current_source="learners")
    cells = {(r["experiment"], r["env"], r["demos"]) for r in learners}
    envs = {(experiment, env) for experiment, env, _ in cells}

    def beside(run: Mapping[str, Any]) -> bool:
        where = (run["experiment"], run["env"], run["demos"])
        if run["method"] == "forger":
            return where in cells and loss_version(run) == CURRENT_LOSS_VERSION
        return run["method"] == "dqn" and where[:2] in envs

    return learners + [run for run in paper_runs if beside(run)]


def learner_sentences(final_rows: Iterable[Mapping[str, Any]], group: GroupKey) -> List[str]:
    """
    Per :data:`LEARNER_COMPARISONS`, in one group: the difference of final-return IQMs and whether the intervals
    separate (by the claims' rule).

    :param final_rows: :func:`cell_table` rows of ``final_return`` of :func:`learner_runs`.
    :param group: ``(experiment, env, demos)``.
    :return: One sentence per comparison.
    """
    rows = _rows_by_key(final_rows)
    sentences = []
    for method, against in LEARNER_COMPARISONS:
        a, b = _lookup(rows, group, against), _lookup(rows, group, method)
        name = f"{short_name(method)} against {short_name(against)}"
        if a is None or b is None:
            missing = [f"`{m}`" for m, row in ((method, b), (against, a)) if row is None]
            sentences.append(f"{name}: not measured yet ({' and '.join(missing)} not run yet).")
            continue
        sentences.append(
            f"{name}: final-return IQM {_fmt(b['iqm'])} against {_fmt(a['iqm'])} ({_signed(b['iqm'] - a['iqm'])}; "
            f"{b['n_seeds']} and {a['n_seeds']} seeds), {_interval_comparison(a, b)}."
        )
    return sentences


# ----------------------------------------------------------------------------------------------------------------
# Does the current-loss ForgER separate from its baselines?
# ----------------------------------------------------------------------------------------------------------------

#: The baselines the current-loss ForgER is set against (each where its experiment's claims name it, or it has runs).
SEPARATION_BASELINES = ("dqfd", "constant-0.5", "constant-0.1", "forget-at-once")


def separation_statements(
    final_rows: Iterable[Mapping[str, Any]], groups: Optional[Sequence[GroupKey]] = None
) -> List[Dict[str, Any]]:
    """
    Per group, whether the final-return interval of ForgER with the current loss separates from those of DQfD,
    the fixed shares and forget-at-once, by the claims' rule (:func:`evaluate_claim`), using only cells whose runs
    were all made with the current loss (:data:`CURRENT_LOSS_VERSION`) on both sides.

    :param final_rows: :func:`cell_table` rows of ``final_return`` (of :func:`select_cells`' runs).
    :param groups: The groups (default: those of :func:`paper_claims`).
    :return: Per group ``experiment``, ``env``, ``demos``, ``forger`` (its row or ``None``), ``comparisons`` (per
        baseline ``baseline``, ``status``: ``"above"``, ``"below"``, ``"overlap"``, ``"too_few_seeds"``,
        ``"not_current"`` (only earlier-loss runs) or ``"not_run"``, and ``cell``) and ``sentence``.
    """
    final_rows = list(final_rows)
    rows = _rows_by_key(final_rows)
    out = []
    for group in groups if groups is not None else _claim_groups(final_rows):
        named = {rule.b for rule in CLAIM_RULES.get(group[0], ())}
        baselines = [b for b in SEPARATION_BASELINES if b in named or (*group, b) in rows]
        forger = rows.get((*group, "forger"))
        prefix = f"{group_title(group)} (final return, current loss only):"
        comparisons: List[Dict[str, Any]] = []
        if forger is None or forger["loss_version"] != CURRENT_LOSS_VERSION:
            why = "no runs" if forger is None else f"only runs of an earlier loss (v{forger['loss_version']})"
            sentence = f"{prefix} not compared yet: ForgER has {why}."
        else:
            clauses = []
            for baseline in baselines:
                row = _lookup(rows, group, baseline)
                name = short_name(baseline)
                if row is None:
                    status, clause = "not_run", f"is not compared with {name}: not run yet"
                elif row["loss_version"] != CURRENT_LOSS_VERSION:
                    status = "not_current"
                    clause = f"is not compared with {name}: its cell has only runs of an earlier loss (v{row['loss_version']})"
                elif min(forger["n_seeds"], row["n_seeds"]) < MIN_SEEDS_TO_DECIDE:
                    status = "too_few_seeds"
                    clause = f"is not compared with {name} ({_describe(row, False)}): fewer than {MIN_SEEDS_TO_DECIDE} seeds"
                else:
                    verdict = _verdict(forger["ci_low"], forger["ci_high"], row["ci_low"], row["ci_high"])
                    status = {"held": "above", "reversed": "below"}.get(verdict, "overlap")
                    clause = {
                        "above": f"separates from {name} ({_describe(row, False)}): higher",
                        "below": f"separates from {name} ({_describe(row, False)}): lower",
                        "overlap": f"does not separate from {name} ({_describe(row, False)}): the intervals overlap",
                    }[status]
                comparisons.append({"baseline": baseline, "status": status, "cell": row})
                clauses.append(clause)
            sentence = f"{prefix} ForgER ({_describe(forger, True)}) " + ("; ".join(clauses) or "has no baseline") + "."
        out.append(
            {
                "experiment": group[0],
                "env": group[1],
                "demos": group[2],
                "forger": forger,
                "comparisons": comparisons,
                "sentence": sentence,
            }
        )
    return out
