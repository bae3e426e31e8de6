"""Aggregation of benchmark run files: IQM and bootstrap intervals, tables, claims, loading, and benchmarks/report.py."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import pytest
from benchmark_scripts import benchmark_script_path, load_benchmark_script
from harness import aggregate
from harness.aggregate import (
    DEMONSTRATOR,
    RUN_FORMAT,
    BenchmarkResultWarning,
    Claim,
    ClaimRule,
    align_curves,
    cell_table,
    evaluate_claims,
    interval_estimate,
    iqm,
    load_runs,
    paper_claims,
)

REPORT_SCRIPT = benchmark_script_path("report")
REPS = 500  # enough for the checks below, and fast
V2_LOSS = {"version": 2, "importance_weights": "buffer", "margin_normalization": "batch", "reward_scale": "auto"}
CURRENT_LOSS = {**V2_LOSS, "version": 3, "margin_temperature": 0.1}  # the smooth margin


def make_run(
    method: str,
    seed: int,
    final: float,
    experiment: str = "tiers",
    env: str = "LunarLander-v2",
    demos: Optional[str] = "lunarlander-high",
    curve_means: Optional[Sequence[float]] = None,
    demo_mean: float = 150.0,
    eval_freq: int = 1000,
    n_episodes: int = 5,
    loss: Any = "current",
    agreement: Optional[float] = None,
) -> Dict[str, Any]:
    """
    A run file's content; its curve rises linearly to ``final`` unless ``curve_means`` is given. ForgER-family runs
    record ``loss`` in their spec (``"current"``: :data:`CURRENT_LOSS`; ``None``: nothing, as the runs of the earlier
    loss); ``agreement`` is stored as ``agreement_after_imitation`` when given.
    """
    offline = method == "bc"
    means = [final] if offline else list(curve_means if curve_means is not None else np.linspace(final - 100.0, final, 4))
    curve = [
        {
            "timesteps": 0 if offline else i * eval_freq,
            "returns": [m - 1.0, m + 1.0] * (n_episodes // 2) + [m] * (n_episodes % 2),
            "mean": m,
        }
        for i, m in enumerate(means)
    ]
    demos = None if method in ("dqn", "qrdqn", "forger-no-demos") else demos
    run: Dict[str, Any] = {
        "format": RUN_FORMAT,
        "run_id": f"{experiment}/{env}/{demos}/{method}/seed{seed}",
        "grid": "test",
        "experiment": experiment,
        "env": env,
        "demos": demos,
        "method": method,
        "method_label": {"forger": "ForgER (linear)", "dqfd": "DQfD"}.get(method, method),
        "seed": seed,
        "budget": (len(means) - 1) * eval_freq,
        "offline": offline,
        "config": {"learning_rate": 1e-4},
        "demo_return": None if demos is None else {"mean": demo_mean, "std": 10.0, "n_episodes": 20},
        "curve": curve,
        "final_return": float(means[-1]),
        "mean_curve_return": float(np.mean(means)),
        "wall_seconds": 10.0,
        "versions": {},
        "finished_at": f"2026-12-14T05:{seed:02d}:00Z",
    }
    if method in aggregate.FORGER_FAMILY and loss is not None:
        run["spec"] = {"loss": dict(CURRENT_LOSS) if loss == "current" else dict(loss)}
    if agreement is not None:
        run["agreement_after_imitation"] = agreement
    return run


def write_runs(root: Path, runs: Sequence[Dict[str, Any]]) -> None:
    for run in runs:
        path = root / "runs" / (run["run_id"].replace("None", "no-demos") + ".json")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(run))


def tables_of(runs: Sequence[Dict[str, Any]]) -> Dict[str, List[Dict[str, Any]]]:
    return {metric: cell_table(runs, metric, reps=REPS, backend="numpy") for metric in aggregate.METRICS}


# ---------------------------------------------------------------------------------------------------------------
# IQM and intervals
# ---------------------------------------------------------------------------------------------------------------


def test_iqm_hand_computed() -> None:
    # n=8: int(0.25 * 8) = 2 values cut at each end -> mean(3, 4, 5, 6) = 4.5
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    # n=10 (not a multiple of 4): int(0.25 * 10) = int(2.5) = 2 cut at each end (rounded down, as scipy's trim_mean).
    # sorted: 1 2 3 4 5 6 7 8 10 100 -> keep 3 4 5 6 7 8 -> 33 / 6 = 5.5 (the outlier 100 has no effect)
    assert iqm([10, 1, 7, 3, 100, 4, 2, 8, 6, 5]) == pytest.approx(5.5)
    # n=5: int(1.25) = 1 cut at each end: sorted 0 1 2 3 50 -> mean(1, 2, 3) = 2
    assert iqm([3, 50, 0, 2, 1]) == pytest.approx(2.0)
    # n=3: int(0.75) = 0, nothing is cut: the plain mean
    assert iqm([1, 2, 9]) == pytest.approx(4.0)
    assert math.isnan(iqm([]))


def test_iqm_matches_scipy_trim_mean() -> None:
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for n in range(1, 23):
        x = rng.normal(size=n) * 100
        assert iqm(x) == pytest.approx(float(stats.trim_mean(x, 0.25)), abs=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_interval_contains_point_and_collapses(backend: str) -> None:
    scores = [100.0, 140.0, 90.0, 180.0, 120.0]
    point, low, high = interval_estimate(scores, reps=REPS, seed=1, backend=backend)
    assert point == pytest.approx(iqm(scores))
    assert min(scores) <= low <= point <= high <= max(scores)
    assert low < high
    assert interval_estimate([7.0, 7.0, 7.0], reps=REPS, backend=backend) == (7.0, 7.0, 7.0)
    assert interval_estimate([3.5], reps=REPS, backend=backend) == (3.5, 3.5, 3.5)
    assert all(math.isnan(v) for v in interval_estimate([], backend=backend))


def test_numpy_interval_reproducible() -> None:
    scores = np.random.default_rng(3).normal(size=6)
    assert interval_estimate(scores, reps=REPS, seed=5, backend="numpy") == interval_estimate(
        scores, reps=REPS, seed=5, backend="numpy"
    )


def test_numpy_fallback_agrees_with_rliable() -> None:
    if aggregate._rliable() is None:
        pytest.skip("rliable cannot be imported here (on pandas 3, arch 7.2 fails to import)")
    scores = np.array([12.0, 55.0, 31.0, 70.0, 18.0, 44.0, 90.0, 25.0])
    state = np.random.get_state()
    ours = interval_estimate(scores, reps=4000, seed=0, backend="numpy")
    theirs = interval_estimate(scores, reps=4000, seed=0, backend="rliable")
    assert np.array_equal(np.random.get_state()[1], state[1])  # rliable's use of the global generator is undone
    assert ours.point == pytest.approx(theirs.point)
    # same bootstrap, different random draws: bounds agree up to Monte Carlo error (a few % of the spread)
    spread = scores.max() - scores.min()
    assert ours.low == pytest.approx(theirs.low, abs=0.05 * spread)
    assert ours.high == pytest.approx(theirs.high, abs=0.05 * spread)


def test_align_curves_common_grid_and_truncation() -> None:
    a = [{"timesteps": t, "mean": float(t)} for t in (0, 10, 20, 30)]
    b = [{"timesteps": t, "mean": float(t) + 1} for t in (0, 10, 20)]
    steps, values = align_curves([a, b])
    assert steps.tolist() == [0, 10, 20]
    assert values.tolist() == [[0, 10, 20], [1, 11, 21]]
    # no shared grid beyond one point: cut to the shortest and average the timesteps
    c = [{"timesteps": t, "mean": 1.0} for t in (0, 11, 21)]
    d = [{"timesteps": t, "mean": 2.0} for t in (0, 13, 23, 33)]
    steps, values = align_curves([c, d])
    assert steps.tolist() == [0, 12, 22]
    assert values.shape == (2, 3)


# ---------------------------------------------------------------------------------------------------------------
# Tables and claims
# ---------------------------------------------------------------------------------------------------------------


def test_cell_table_seed_counts_and_dqn_shared() -> None:
    runs = [make_run("forger", s, 200.0 + s) for s in range(3)] + [make_run("dqfd", s, 100.0) for s in range(2)]
    runs += [make_run("dqn", 0, 50.0)]
    rows = {r["method"]: r for r in cell_table(runs, reps=REPS, backend="numpy")}
    assert {m: r["n_seeds"] for m, r in rows.items()} == {"forger": 3, "dqfd": 2, "dqn": 1}
    assert rows["forger"]["seeds"] == [0, 1, 2]
    assert rows["forger"]["iqm"] == pytest.approx(201.0)
    assert rows["dqn"]["demos"] is None and rows["dqn"]["demo_return"] is None
    assert rows["forger"]["demo_return"]["mean"] == 150.0
    text = aggregate.markdown_tables(tables_of(runs))["tiers"]
    assert "| method | seeds | final return IQM [95% CI] | mean-over-curve IQM [95% CI] |" in text
    assert "| ForgER (linear) (`forger`) | 3 |" in text
    assert "| DQfD (`dqfd`) | 2 |" in text
    assert "(`dqn`) (no demos) | 1 | 50.0 (1 seed, no CI)" in text
    assert "Demonstrations (`lunarlander-high`): mean return 150.0" in text


def _claim(runs: Sequence[Dict[str, Any]], b: str, metric: str = "final_return") -> aggregate.ClaimResult:
    claim = Claim("tiers", "LunarLander-v2", "lunarlander-high", ClaimRule("forger", b, metric, "test"))
    return evaluate_claims(tables_of(runs), [claim])[0]


def test_claim_held_reversed_overlap_not_run() -> None:
    forger = [make_run("forger", s, v) for s, v in enumerate([180.0, 190.0, 200.0])]
    low = [make_run("dqfd", s, v) for s, v in enumerate([100.0, 110.0, 120.0])]
    held = _claim(forger + low, "dqfd")
    assert held.status == "held"
    a, b = held.a, held.b
    assert a is not None and b is not None and a["n_seeds"] == b["n_seeds"] == 3
    assert 180.0 <= a["ci_low"] < 190.0 < a["ci_high"] <= 200.0 and b["ci_high"] < a["ci_low"]
    assert held.sentence == (
        f"LunarLander-v2, high demos (final return; test): ForgER (IQM 190.0 [{a['ci_low']:.1f}, {a['ci_high']:.1f}], "
        f"3 seeds) beats DQfD (110.0 [{b['ci_low']:.1f}, {b['ci_high']:.1f}], 3 seeds): held."
    )
    high = [make_run("dqfd", s, v) for s, v in enumerate([300.0, 310.0, 320.0])]
    assert _claim(forger + high, "dqfd").status == "reversed"
    assert _claim(forger + high, "dqfd").sentence.endswith(": reversed.")
    close = [make_run("dqfd", s, v) for s, v in enumerate([170.0, 195.0, 210.0])]
    overlap = _claim(forger + close, "dqfd")
    assert overlap.status == "overlap" and overlap.sentence.endswith(": not resolved (intervals overlap).")
    missing = _claim(forger, "dqfd")
    assert missing.status == "not_run"
    assert missing.sentence.endswith("beats DQfD: not run yet (no runs of DQfD).")
    assert _claim([], "dqfd").sentence.endswith("not run yet (no runs of ForgER and DQfD).")


def test_claim_against_demonstrator_and_dqn_curve() -> None:
    forger = [make_run("forger", s, v, demo_mean=150.0) for s, v in enumerate([180.0, 190.0, 200.0])]
    result = _claim(forger, DEMONSTRATOR)
    assert result.status == "held" and result.constant == 150.0
    assert "beats the demonstrator (mean demonstration return 150.0): held." in result.sentence
    assert _claim([], DEMONSTRATOR).sentence.endswith("beats the demonstrator: not run yet (no runs of ForgER).")
    below = [make_run("forger", s, v, demo_mean=250.0) for s, v in enumerate([180.0, 190.0, 200.0])]
    assert _claim(below, DEMONSTRATOR).status == "reversed"
    # DQN has no demos: it is found in every tier; the comparison uses the mean over the curve
    dqn = [make_run("dqn", s, 200.0, curve_means=[0.0, 0.0, 0.0, 200.0]) for s in range(3)]
    fast = [make_run("forger", s, 200.0, curve_means=[150.0, 180.0, 190.0, 200.0]) for s in range(3)]
    curve = _claim(fast + dqn, "dqn", "mean_curve_return")
    assert curve.status == "held" and "(mean return over the learning curve; test)" in curve.sentence
    assert _claim(fast + dqn, "dqn", "final_return").status == "overlap"  # same final return: identical points


def test_claims_with_too_few_seeds_are_not_decided() -> None:
    result = _claim([make_run("forger", 0, 200.0), make_run("dqfd", 0, 100.0)], "dqfd")
    assert result.status == "too_few_seeds"
    assert result.sentence.endswith(
        "ForgER (IQM 200.0, 1 seed) beats DQfD (100.0, 1 seed): not decided (fewer than 3 seeds); "
        "the point estimate of ForgER is higher."
    )
    # two seeds on one side are still too few, even with intervals far apart
    two = [make_run("forger", s, v) for s, v in enumerate([300.0, 310.0])] + [
        make_run("dqfd", s, v) for s, v in enumerate([100.0, 110.0, 120.0])
    ]
    assert _claim(two, "dqfd").status == "too_few_seeds"


def test_paper_claims_cover_the_grid() -> None:
    listed = paper_claims()
    per_experiment = {e: sum(c.experiment == e for c in listed) for e in ("tiers", "discretization", "classic")}
    # 3 tiers x 7 rules, 2 envs x 4 rules, 3 envs x 2 demos x 2 rules
    assert per_experiment == {"tiers": 21, "discretization": 8, "classic": 12}
    results = evaluate_claims(tables_of([]), listed)
    assert all(r.status == "not_run" for r in results)


# ---------------------------------------------------------------------------------------------------------------
# Loading and the report script
# ---------------------------------------------------------------------------------------------------------------


def test_load_runs_skips_corrupted_and_invalid(tmp_path: Path) -> None:
    write_runs(tmp_path, [make_run("forger", 0, 1.0), make_run("forger", 1, 2.0)])
    (tmp_path / "runs" / "truncated.json").write_text('{"format": "sb3_forger.benchmark.run/1", "curve": [')
    (tmp_path / "runs" / "wrong_format.json").write_text(json.dumps({**make_run("dqfd", 0, 1.0), "format": "other/2"}))
    (tmp_path / "runs" / "no_curve.json").write_text(json.dumps({**make_run("dqfd", 1, 1.0), "curve": []}))
    with pytest.warns(BenchmarkResultWarning) as record:
        runs = load_runs(str(tmp_path))
    assert [(r["method"], r["seed"]) for r in runs] == [("forger", 0), ("forger", 1)]
    messages = " ".join(str(w.message) for w in record)
    assert "truncated.json" in messages and "wrong_format.json" in messages and "no_curve.json" in messages
    with pytest.warns(BenchmarkResultWarning, match="does not exist"):
        assert load_runs(str(tmp_path / "missing")) == []


def _fake_grid() -> List[Dict[str, Any]]:
    runs = []
    for s in range(3):
        runs += [make_run("forger", s, 200.0 + 5 * s), make_run("dqfd", s, 120.0 + 5 * s), make_run("bc", s, 90.0 + s)]
        runs += [make_run("forger", s, 100.0 + s, demos="lunarlander-low", demo_mean=-50.0)]
    runs += [make_run("dqn", s, 150.0) for s in range(2)]
    classic = [
        make_run(m, 0, 10.0, experiment="classic", env="CartPole-v1", demos="cartpole-high") for m in ("forger", "dqfd")
    ]
    # the runner stores the cell, protocol included, under "spec"
    runs += [{**run, "spec": {**run["spec"], "eval_freq": 1000, "eval_episodes": 5, "budget": 3000}} for run in classic]
    return runs


def _report_module() -> Any:
    return load_benchmark_script("report")


def test_report_end_to_end(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    results, out = tmp_path / "results" / "paper", tmp_path / "out"
    write_runs(results, _fake_grid())
    out.mkdir()
    notes = "<!-- notes:start -->\nThe medium tier is still running.\n<!-- notes:end -->"
    (out / "REPORT.md").write_text(f"# old report\n\nstale numbers 999\n\n{notes}\n\nmore stale text\n")
    args = ["--results", str(results), "--out", str(out), "--reps", "200", "--backend", "numpy"]
    # in-process first (the import of sb3_forger is already paid for), then once more as a script below
    assert _report_module().main(args) == 0
    report = (out / "REPORT.md").read_text()
    tables = (results / "tables.md").read_text()
    summary = json.loads((results / "summary.json").read_text())

    assert notes in report and "stale" not in report
    assert "### LunarLander-v2, high demos" in report and "### LunarLander-v2, low demos" in report
    assert re.search(r"\| ForgER \(linear\) \(`forger`\) \| 3 \| 205\.0 \[20\d\.\d, 2\d\d\.\d\] \|", report)
    assert "| ForgER (linear) (`forger`) | 3 | 205.0 [" in tables
    assert "(final return; forgetting the demonstrations beats keeping them as DQfD does): ForgER (IQM 205.0 [" in report
    assert "not run yet (no runs of constant share 0.5)" in report
    assert "## Seeds per cell" in report and "| tiers | LunarLander-v2 | — | `dqn` | — | 0, 1 | 2 |" in report
    # the protocol comes from the runs: 1000-step spacing, 5 episodes per point, budget 3000
    assert "every 1,000 steps (curve spacing), 5 episodes per point, 4 points" in report and "3,000" in report
    assert "every 1,000 steps (eval_freq), 5 episodes per point, 4 points" in report
    plots = sorted(p.name for p in (results / "plots").iterdir())
    assert plots == [
        "classic__CartPole-v1__cartpole-high.png",
        "tiers__LunarLander-v2__lunarlander-high.png",
        "tiers__LunarLander-v2__lunarlander-low.png",
    ]
    assert "](../results/paper/plots/tiers__LunarLander-v2__lunarlander-high.png)" in report
    assert all((results / "plots" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in plots)

    assert summary["format"] == "sb3_forger.benchmark.summary/1" and len(summary["generated_from"]) == len(_fake_grid())
    cells = {(c["env"], c["demos"], c["method"]): c for c in summary["cells"]["final_return"]}
    assert cells[("LunarLander-v2", "lunarlander-high", "forger")]["n_seeds"] == 3
    assert cells[("LunarLander-v2", None, "dqn")]["n_seeds"] == 2
    statuses = {(c["demos"], c["b"]): c["status"] for c in summary["claims"] if c["env"] == "LunarLander-v2"}
    assert statuses[("lunarlander-high", "dqfd")] == "held"
    assert statuses[("lunarlander-high", "bc")] == "held"
    assert statuses[("lunarlander-low", "dqfd")] == "not_run"
    assert statuses[("lunarlander-medium", "dqfd")] == "not_run"
    curve = next(c for c in summary["curves"] if c["demos"] == "lunarlander-high" and c["method"] == "forger")
    assert curve["timesteps"] == [0, 1000, 2000, 3000] and curve["n_seeds"] == 3

    # regenerating keeps the (edited) notes and rewrites everything else
    edited = report.replace("The medium tier is still running.", "Edited by hand.")
    (out / "REPORT.md").write_text(edited + "\nappended junk\n")
    done = subprocess.run(
        [sys.executable, str(REPORT_SCRIPT), *args], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "wrote" in done.stdout
    again = (out / "REPORT.md").read_text()
    assert "Edited by hand." in again and "appended junk" not in again
    assert again.replace("Edited by hand.", "The medium tier is still running.") == report


# ---------------------------------------------------------------------------------------------------------------
# Loss versions: cell selection, the loss column, the imitating phase, the ablation, the separation statements
# ---------------------------------------------------------------------------------------------------------------

V1 = None  # make_run(loss=V1): a ForgER-family run of the earlier loss, which records no loss


def test_loss_lists_match_the_methods() -> None:
    from harness.methods import LOSS_SETTINGS, LOSS_VERSION, METHODS

    assert set(aggregate.FORGER_FAMILY) == {name for name, method in METHODS.items() if method.family == "forger"}
    assert aggregate.CURRENT_LOSS_VERSION == LOSS_VERSION
    assert aggregate.LOSS_SETTING_NAMES == LOSS_SETTINGS
    assert set(aggregate.METHOD_ORDER) >= set(METHODS)  # every method has its place in the tables


def test_loss_version_and_label() -> None:
    current = make_run("forger", 0, 1.0)
    assert aggregate.loss_version(current) == 3
    assert aggregate.loss_label(current) == "v3 (buffer, batch, auto, margin temperature 0.1)"
    weights = make_run("forger-weights-fix", 0, 1.0, loss={**V2_LOSS, "reward_scale": 1.0})
    assert aggregate.loss_version(weights) == 2 and aggregate.loss_label(weights) == "v2 (buffer, batch, 1)"
    earlier = make_run("dqfd", 0, 1.0, loss=V1)
    assert aggregate.loss_version(earlier) == 1 and aggregate.loss_label(earlier) == "v1 (earlier loss)"
    for method in ("bc", "sqil", "gail", "dqn"):
        unchanged = make_run(method, 0, 1.0)
        assert aggregate.loss_version(unchanged) is None and aggregate.loss_label(unchanged) == "—"


def test_load_runs_rejects_malformed_loss_and_agreement(tmp_path: Path) -> None:
    good = make_run("forger", 0, 1.0, agreement=0.5)
    bad_loss = {**make_run("forger", 1, 1.0), "spec": {"loss": {"version": "2"}}}
    bad_agreement = make_run("forger", 2, 1.0, agreement=1.5)
    write_runs(tmp_path, [good, bad_loss, bad_agreement])
    with pytest.warns(BenchmarkResultWarning) as record:
        runs = load_runs(str(tmp_path))
    assert [r["seed"] for r in runs] == [0]
    messages = " ".join(str(w.message) for w in record)
    assert "integer 'version'" in messages and "'agreement_after_imitation' is 1.5" in messages


def test_select_cells_prefers_the_current_loss_and_never_mixes() -> None:
    current = [make_run("forger", s, v) for s, v in ((0, 300.0), (1, 310.0))]  # current loss, seeds 0 and 1
    current += [make_run("bc", s, 90.0 + s) for s in range(3)]
    earlier = [make_run("forger", s, 100.0 + s, loss=V1) for s in range(5)]  # earlier loss, seeds 0..4
    earlier += [make_run("dqfd", s, v, loss=V1) for s, v in enumerate([100.0, 110.0, 120.0])]
    runs = aggregate.select_cells(current, earlier, current_source="paper", earlier_source="paper-loss1")
    cells = {m: [(r["seed"], r["_source"]) for r in runs if r["method"] == m] for m in ("forger", "dqfd", "bc")}
    # the forger cell keeps only its two current-loss seeds: none of the five earlier-loss seeds joins them
    assert cells == {
        "forger": [(0, "paper"), (1, "paper")],
        "dqfd": [(0, "paper-loss1"), (1, "paper-loss1"), (2, "paper-loss1")],
        "bc": [(0, "paper"), (1, "paper"), (2, "paper")],
    }
    tables = tables_of(runs)
    rows = {r["method"]: r for r in tables["final_return"]}
    # 2 seeds: int(0.25 * 2) = 0 cut, so the IQM is the mean (300 + 310) / 2; dqfd (100 + 110 + 120) / 3
    assert rows["forger"]["iqm"] == pytest.approx(305.0) and rows["forger"]["n_seeds"] == 2
    assert rows["dqfd"]["iqm"] == pytest.approx(110.0)
    assert (rows["forger"]["loss"], rows["dqfd"]["loss"], rows["bc"]["loss"]) == (
        "v3 (buffer, batch, auto, margin temperature 0.1)",
        "v1 (earlier loss)",
        "—",
    )
    assert (rows["forger"]["loss_version"], rows["dqfd"]["loss_version"], rows["bc"]["loss_version"]) == (3, 1, None)
    assert (rows["forger"]["source"], rows["dqfd"]["source"]) == ("paper", "paper-loss1")
    lines = aggregate.markdown_group_table(("tiers", "LunarLander-v2", "lunarlander-high"), tables).splitlines()
    assert lines[0] == "| method | seeds | final return IQM [95% CI] | mean-over-curve IQM [95% CI] | loss |"
    forger_line = next(line for line in lines if "(`forger`)" in line)
    assert forger_line.startswith("| ForgER (linear) (`forger`) | 2 | 305.0 [") and forger_line.endswith(
        "| v3 (buffer, batch, auto, margin temperature 0.1) |"
    )
    assert next(line for line in lines if "(`dqfd`)" in line).endswith("| v1 (earlier loss) |")
    assert next(line for line in lines if "(`bc`)" in line).endswith("| — |")
    # a claim that sets a current-loss cell against an earlier-loss one says so
    sentence = _claim(runs, "dqfd").sentence
    assert "ForgER (IQM 305.0 [" in sentence and "], 2 seeds) beats DQfD (110.0 [" in sentence
    assert "], 3 seeds, earlier loss v1): not decided" in sentence


def test_select_cells_drops_older_runs_in_the_same_folder() -> None:
    # a grid half rerun with the smooth margin: seed 0 of the current loss, seed 1 of the hard max, seed 2 of v1
    mixed = [make_run("forger", 0, 300.0), make_run("forger", 1, 100.0, loss=V2_LOSS), make_run("forger", 2, 1.0, loss=V1)]
    with pytest.warns(BenchmarkResultWarning, match="2 run.* of an older loss in 'paper' left out"):
        runs = aggregate.select_cells(mixed, [], current_source="paper", earlier_source="paper-loss1")
    assert [(r["seed"], aggregate.loss_version(r)) for r in runs] == [(0, 3)]
    # only earlier-loss runs in the current folder, more of them in the earlier one: one folder, never both
    runs = aggregate.select_cells(
        [make_run("forger", 0, 1.0, loss=V1)], [make_run("forger", s, 2.0, loss=V1) for s in range(3)], "a", "b"
    )
    assert [(r["seed"], r["_source"]) for r in runs] == [(0, "a")]
    with pytest.raises(ValueError, match="different names"):
        aggregate.select_cells([], [], "paper", "paper")


def test_imitation_table() -> None:
    high = ("tiers", "LunarLander-v2", "lunarlander-high")
    runs = [make_run("forger", s, v, agreement=a) for s, v, a in ((0, 200.0, 0.5), (1, 210.0, 0.7), (2, 220.0, 0.9))]
    runs += [make_run("dqfd", s, 100.0 + 10 * s, loss=V1) for s in range(3)]
    # BC: its one point is its final return; seed 2 ran before the agreement was recorded
    runs += [make_run("bc", s, 90.0 + s, agreement=a) for s, a in ((0, 0.6), (1, 0.8), (2, None))]
    runs += [make_run("forger-no-demos", s, 0.0) for s in range(2)]  # no demonstrations: no imitating phase
    runs += [make_run("forger", 0, 50.0, demos="lunarlander-low", agreement=0.25)]
    rows = tables_of(runs)["final_return"]
    entries = aggregate.imitation_rows(rows, high)
    assert [e["method"] for e in entries] == ["forger", "dqfd", "bc"]
    forger, dqfd, bc = entries
    # first points: make_run's curve starts 100 below the final return -> (100 + 110 + 120) / 3
    assert forger["agreement"] == pytest.approx(0.7) and forger["first_return"] == pytest.approx(110.0)
    assert dqfd["agreement"] is None and dqfd["first_return"] == pytest.approx(10.0)  # (0 + 10 + 20) / 3
    assert bc["agreement"] == pytest.approx(0.7) and bc["agreement_seeds"] == 2 and bc["first_return"] == pytest.approx(91.0)
    assert aggregate.markdown_imitation_table(entries).splitlines() == [
        "| method | loss | seeds | agreement after imitation | greedy return at the first point |",
        "|---|---|---:|---:|---:|",
        "| ForgER (linear) (`forger`) | v3 (buffer, batch, auto, margin temperature 0.1) | 3 | 70.0% | 110.0 |",
        "| DQfD (`dqfd`) | v1 (earlier loss) | 3 | not measured | 10.0 |",
        "| bc (`bc`) | — | 3 | 70.0% (2 of 3 seeds) | 91.0 |",
    ]
    low = aggregate.imitation_rows(rows, ("tiers", "LunarLander-v2", "lunarlander-low"))
    assert [(e["method"], e["n_seeds"]) for e in low] == [("forger", 1), ("bc", 0)]
    assert aggregate.markdown_imitation_table(low).splitlines()[-1] == "| BC (`bc`) | — | 0 | not run yet | not run yet |"
    assert aggregate.imitation_rows(rows, ("tiers", "LunarLander-v2", None)) == []


def _ablation_fixture() -> Dict[str, List[Dict[str, Any]]]:
    weights_loss = {**V2_LOSS, "reward_scale": 1.0}  # the hard-max margin, as the ablation grid's arm
    imitation_loss = {**CURRENT_LOSS, "importance_weights": "mixture", "margin_normalization": "demo"}
    neither_loss = {**V2_LOSS, "importance_weights": "mixture", "margin_normalization": "demo", "reward_scale": 1.0}
    three = (0, 1, 2)
    current = [make_run("forger", s, 300.0 + 10 * s, agreement=0.95) for s in three]  # high: both
    current += [make_run("forger", s, 100.0 + 10 * s, demos="lunarlander-low", agreement=0.9) for s in three]  # low: both
    earlier = [make_run("forger", s, 50.0 + 10 * s, loss=V1) for s in three]  # high: replaced by forger-neither-fix
    earlier += [make_run("forger", s, -10.0 + 10 * s, demos="lunarlander-medium", loss=V1) for s in three]
    earlier += [make_run("forger", s, 300.0 + 10 * s, demos="lunarlander-low", loss=V1) for s in three]
    ablation = [make_run("forger-neither-fix", s, 100.0 + 10 * s, loss=neither_loss, agreement=0.3) for s in three]
    ablation += [make_run("forger-imitation-fix", s, 200.0 + 10 * s, loss=imitation_loss, agreement=0.9) for s in three]
    ablation += [make_run("forger-weights-fix", s, 100.0 + 10 * s, loss=weights_loss, agreement=0.4) for s in three]
    ablation += [
        make_run("forger-imitation-fix", s, 0.0, demos="lunarlander-low", loss=imitation_loss, agreement=0.8) for s in (0, 1)
    ]
    # a seed of the arm run before the smooth margin: the arm's cell keeps its runs of the newest loss only
    hard_imitation_loss = {**V2_LOSS, "importance_weights": "mixture", "margin_normalization": "demo"}
    ablation += [make_run("forger-imitation-fix", 3, 900.0, loss=hard_imitation_loss)]
    return {"current": current, "earlier": earlier, "ablation": ablation}


def test_ablation_arms_and_sentences() -> None:
    runs = _ablation_fixture()
    rows = aggregate.ablation_table(
        runs["current"],
        runs["earlier"],
        runs["ablation"],
        reps=REPS,
        backend="numpy",
        current_source="paper",
        earlier_source="paper-loss1",
        ablation_source="ablation",
    )
    table = {(r["demos"].split("-")[1], r["arm"]): r for r in rows}
    assert [(r["demos"].split("-")[1], r["arm"]) for r in rows] == [
        (tier, arm) for tier in ("high", "medium", "low") for arm in ("neither", "imitation", "weights", "both")
    ]
    summary = {
        key: (r["method"], r["source"], r["n_seeds"], None if r["agreement"] is None else round(r["agreement"], 9))
        for key, r in table.items()
    }
    assert summary[("high", "neither")] == ("forger-neither-fix", "ablation", 3, 0.3)  # not the earlier-loss forger
    assert summary[("high", "imitation")] == ("forger-imitation-fix", "ablation", 3, 0.9)
    assert summary[("high", "weights")] == ("forger-weights-fix", "ablation", 3, 0.4)
    assert summary[("high", "both")] == ("forger", "paper", 3, 0.95)
    assert summary[("medium", "neither")] == ("forger", "paper-loss1", 3, None)  # no forger-neither-fix there yet
    assert summary[("medium", "imitation")] == ("forger-imitation-fix", None, 0, None)
    assert summary[("medium", "both")] == ("forger", None, 0, None)  # the earlier-loss runs are never "both"
    # three seeds: the IQM is the plain mean
    assert [table[("high", arm)]["iqm"] for arm in ("neither", "imitation", "weights", "both")] == pytest.approx(
        [110.0, 210.0, 110.0, 310.0]
    )
    assert table[("high", "both")]["mean"] == pytest.approx(310.0)
    assert table[("high", "weights")]["loss"] == "v2 (buffer, batch, 1)"
    assert table[("medium", "neither")]["loss"] == "v1 (earlier loss)"

    high = aggregate.ablation_sentences([r for r in rows if r["demos"] == "lunarlander-high"])
    # scores 100..120 against 200..220: every bootstrap interval lies within its scores, so the intervals separate
    assert high == [
        "The imitation fix alone (neither → imitation fix only): final-return IQM +100.0 (110.0 → 210.0; means 110.0 → "
        "210.0), the intervals separate (higher); agreement after imitation 30.0% → 90.0%.",
        "The weights fix alone (neither → weights fix only): final-return IQM +0.0 (110.0 → 110.0; means 110.0 → "
        "110.0), the intervals overlap; agreement after imitation 30.0% → 40.0%.",
        "The imitation fix on top of the weights fix (weights fix only → both): final-return IQM +200.0 (110.0 → 310.0; "
        "means 110.0 → 310.0), the intervals separate (higher); agreement after imitation 40.0% → 95.0%.",
        "The weights fix on top of the imitation fix (imitation fix only → both): final-return IQM +100.0 (210.0 → "
        "310.0; means 210.0 → 310.0), the intervals separate (higher); agreement after imitation 90.0% → 95.0%.",
        "Both changes together (neither → both): final-return IQM +200.0 (110.0 → 310.0; means 110.0 → 310.0), the "
        "intervals separate (higher); agreement after imitation 30.0% → 95.0%.",
    ]
    medium = aggregate.ablation_sentences([r for r in rows if r["demos"] == "lunarlander-medium"])
    assert medium[0] == (
        "The imitation fix alone (neither → imitation fix only): not measured yet (*imitation fix only* not run yet)."
    )
    assert medium[2] == (
        "The imitation fix on top of the weights fix (weights fix only → both): not measured yet (*weights fix only* and "
        "*both* not run yet)."
    )
    low = aggregate.ablation_sentences([r for r in rows if r["demos"] == "lunarlander-low"])
    # earlier loss 300..320 against the current loss 100..120: lower, intervals apart
    assert low[4] == (
        "Both changes together (neither → both): final-return IQM -200.0 (310.0 → 110.0; means 310.0 → 110.0), the "
        "intervals separate (lower); agreement after imitation not measured → 90.0%."
    )
    # the imitation fix has two seeds there: its interval is not compared
    assert "too few seeds to compare the intervals (fewer than 3 on a side)" in low[0]
    with pytest.raises(ValueError, match="lack the arms"):
        aggregate.ablation_sentences(rows[:2])


def test_separation_statements() -> None:
    runs = [make_run("forger", s, 300.0 + 10 * s) for s in range(3)]
    runs += [make_run("dqfd", s, 100.0 + 10 * s) for s in range(3)]  # below ForgER's scores: separated
    runs += [make_run("constant-0.5", s, 300.0 + 10 * s) for s in range(3)]  # the same scores: overlap
    runs += [make_run("forget-at-once", s, 0.0 + s, loss=V1) for s in range(3)]  # earlier loss: not compared
    runs += [make_run("forger", s, 50.0, demos="lunarlander-medium", loss=V1) for s in range(3)]
    cartpole = {"experiment": "classic", "env": "CartPole-v1", "demos": "cartpole-high"}
    runs += [make_run("forger", s, 10.0 + s, **cartpole) for s in range(3)]
    runs += [make_run("dqfd", s, 100.0 + 10 * s, **cartpole) for s in range(3)]  # above ForgER: lower
    acrobot = {"experiment": "classic", "env": "Acrobot-v1", "demos": "acrobot-high"}
    runs += [make_run("forger", s, 10.0 + s, **acrobot) for s in range(2)]
    runs += [make_run("dqfd", s, 100.0 + s, **acrobot) for s in range(3)]
    rows = tables_of(runs)["final_return"]
    statements = {(s["env"], s["demos"]): s for s in aggregate.separation_statements(rows)}
    status = {key: [(c["baseline"], c["status"]) for c in s["comparisons"]] for key, s in statements.items()}
    assert status[("LunarLander-v2", "lunarlander-high")] == [
        ("dqfd", "above"),
        ("constant-0.5", "overlap"),
        ("forget-at-once", "not_current"),
    ]
    assert status[("CartPole-v1", "cartpole-high")] == [("dqfd", "below")]  # classic claims name DQfD only
    assert status[("Acrobot-v1", "acrobot-high")] == [("dqfd", "too_few_seeds")]
    assert status[("LunarLander-v2", "lunarlander-medium")] == [] and status[("LunarLander-v2", "lunarlander-low")] == []
    by_key = {(r["demos"], r["method"]): r for r in rows}

    def interval(demos: str, method: str) -> str:
        row = by_key[(demos, method)]
        return f"{row['iqm']:.1f} [{row['ci_low']:.1f}, {row['ci_high']:.1f}]"

    assert statements[("LunarLander-v2", "lunarlander-high")]["sentence"] == (
        "LunarLander-v2, high demos (final return, current loss only): ForgER (IQM "
        f"{interval('lunarlander-high', 'forger')}, 3 seeds) separates from DQfD ({interval('lunarlander-high', 'dqfd')}, "
        "3 seeds): higher; does not separate from constant share 0.5 "
        f"({interval('lunarlander-high', 'constant-0.5')}, 3 seeds): the intervals overlap; is not compared with "
        "forget-at-once: its cell has only runs of an earlier loss (v1)."
    )
    assert interval("lunarlander-high", "forger").startswith("310.0 [") and interval("lunarlander-high", "dqfd").startswith(
        "110.0 ["
    )
    assert statements[("CartPole-v1", "cartpole-high")]["sentence"].endswith("3 seeds): lower.")
    assert statements[("LunarLander-v2", "lunarlander-medium")]["sentence"] == (
        "LunarLander-v2, medium demos (final return, current loss only): not compared yet: ForgER has only runs of an "
        "earlier loss (v1)."
    )
    assert statements[("LunarLander-v2", "lunarlander-low")]["sentence"].endswith("not compared yet: ForgER has no runs.")


def test_report_with_earlier_loss_and_ablation(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    results, out = tmp_path / "results" / "paper", tmp_path / "out"
    fixture = _ablation_fixture()
    current = fixture["current"] + [make_run("bc", s, 90.0 + s) for s in range(3)]
    current += [make_run("forger-no-demos", s, 20.0) for s in range(2)]
    earlier = fixture["earlier"] + [make_run("dqfd", s, 100.0 + 10 * s, loss=V1) for s in range(3)]
    write_runs(results, current)
    write_runs(tmp_path / "results" / "paper-loss1", earlier)  # found beside --results by default
    write_runs(tmp_path / "results" / "ablation", fixture["ablation"])
    out.mkdir()
    args = ["--results", str(results), "--out", str(out), "--reps", "200", "--backend", "numpy"]
    assert _report_module().main(args) == 0
    report = (out / "REPORT.md").read_text()
    tables = (results / "tables.md").read_text()
    summary = json.loads((results / "summary.json").read_text())

    # from the earlier loss: the medium tier's forger and the high tier's dqfd (3 + 3); its high and low forger runs
    # are replaced by the current loss's
    assert f"17 runs: 11 from `{results}` and 6 run with the earlier loss from" in report
    assert "**v1** the first loss" in report and "\n\n\n" not in report
    # the high tier's forger cell is the current loss's 3 seeds (300..320), not the earlier loss's (50..70)
    current_label = r"v3 \(buffer, batch, auto, margin temperature 0\.1\)"
    assert re.search(r"\| ForgER \(linear\) \(`forger`\) \| 3 \| 310\.0 \[.*\| " + current_label + r" \|", report)
    assert re.search(r"\| DQfD \(`dqfd`\) \| 3 \| 110\.0 \[.*\| v1 \(earlier loss\) \|", report)
    assert "(`forger-no-demos`) (no demos) | 2 | 20.0 [" in report
    imitating = "| ForgER (linear) (`forger`) | v3 (buffer, batch, auto, margin temperature 0.1) | 3 | 95.0% | 210.0 |"
    assert imitating in report
    assert "| DQfD (`dqfd`) | v1 (earlier loss) | 3 | not measured | 10.0 |" in report
    assert "| tiers | LunarLander-v2 | lunarlander-high | `dqfd` | v1 (earlier loss) | 0, 1, 2 | 3 |" in report
    assert "| tiers | LunarLander-v2 | lunarlander-medium | `forger` | v1 (earlier loss) | 0, 1, 2 | 3 |" in report
    assert "ForgER (IQM 310.0 [" in report and "separates from DQfD" not in report  # DQfD's cell is the earlier loss
    assert "is not compared with DQfD: its cell has only runs of an earlier loss (v1)" in report
    ablation = tmp_path / "results" / "ablation"
    imitation_arm = f"`forger-imitation-fix` in `{ablation}` | v3 (mixture, demo, auto, margin temperature 0.1) | 3 |"
    assert f"| high | imitation fix only | {imitation_arm}" in report
    assert f"| medium | neither | `forger` in `{tmp_path / 'results' / 'paper-loss1'}` | v1 (earlier loss) | 3 |" in report
    not_run = "| medium | imitation fix only | `forger-imitation-fix` | — | 0 | not run yet | not run yet | not run yet |"
    assert not_run in report
    assert "- The imitation fix alone (neither → imitation fix only): final-return IQM +100.0 (110.0 → 210.0;" in report
    assert "### Ablation of the two changes (LunarLander tiers)" in tables and "Imitating phase:" in tables

    assert summary["earlier_results"] == str(tmp_path / "results" / "paper-loss1")
    assert summary["ablation_results"] == str(ablation)
    # current: forger high and low, forger-no-demos; earlier: forger medium, dqfd high
    assert summary["loss_counts"] == {"forger_family_cells": 5, "current": 3, "v3": 3, "v1": 2}
    assert "Of the 5 ForgER-family cells, 3 were run with loss v3, 0 were run with loss v2, 2 were run with loss v1" in report
    assert "../paper-loss1/runs/tiers/LunarLander-v2/lunarlander-high/dqfd/seed0.json" in summary["generated_from"]
    assert not any("lunarlander-high/forger/" in p and "paper-loss1" in p for p in summary["generated_from"])
    assert len(summary["ablation"]) == 12 and {s["demos"] for s in summary["separation"]} >= {"lunarlander-high"}

    # a folder given on purpose must exist, and must not be the results folder itself
    for option, folder in (("--earlier-results", tmp_path / "nowhere"), ("--ablation-results", tmp_path / "nowhere")):
        with pytest.raises(SystemExit) as stop:
            _report_module().main([*args, option, str(folder)])
        assert stop.value.code == 2
    with pytest.raises(SystemExit):
        _report_module().main([*args, "--earlier-results", str(results)])


def test_plot_legend_gives_the_loss() -> None:
    from harness.plots import legend_label

    earlier = [make_run("dqfd", s, 1.0, loss=V1) for s in range(3)]
    assert legend_label("dqfd", earlier) == "DQfD (3 seeds, loss v1)"
    assert legend_label("forger", [make_run("forger", 0, 1.0)]) == "ForgER (linear) (1 seed, loss v3)"
    assert legend_label("bc", [make_run("bc", s, 1.0) for s in range(2)]) == "bc (2 seeds)"  # not a ForgER loss


# ---------------------------------------------------------------------------------------------------------------
# The second learner
# ---------------------------------------------------------------------------------------------------------------


def _learner_fixture() -> Dict[str, List[Dict[str, Any]]]:
    paper = []
    for s in range(3):
        paper += [make_run("forger", s, 200.0 + 10 * s), make_run("dqn", s, 100.0 + 10 * s), make_run("dqfd", s, 1.0)]
        paper += [make_run("forger", s, 5.0, demos="lunarlander-low", loss=V1)]  # not a cell of the learners grid
    paper += [make_run("forger", 3, 900.0, demos="lunarlander-high", loss=V1)]  # the earlier loss: left out
    learners = [make_run("forger-qrdqn", s, 300.0 + 10 * s) for s in range(3)]
    learners += [make_run("qrdqn", s, 50.0 + 10 * s) for s in range(3)]
    learners += [make_run("forger-qrdqn", 3, 900.0, loss=V2_LOSS)]  # run with the hard max before it: left out
    return {"paper": paper, "learners": learners}


def test_learner_runs_and_sentences() -> None:
    fixture = _learner_fixture()
    runs = aggregate.learner_runs(fixture["paper"], fixture["learners"])
    # 3 seeds of each of the four methods; no DQfD, no run of an earlier loss, no tier outside the learners grid
    assert sorted((r["method"], r["seed"]) for r in runs) == sorted(
        (m, s) for m in ("forger-qrdqn", "qrdqn", "forger", "dqn") for s in range(3)
    )
    final = tables_of(runs)["final_return"]
    sentences = aggregate.learner_sentences(final, ("tiers", "LunarLander-v2", "lunarlander-high"))
    # IQMs of three seeds are their means: 310, 60, 210, 110; each pair's seeds lie wholly apart
    assert sentences == [
        "ForgER on QR-DQN against QR-DQN: final-return IQM 310.0 against 60.0 (+250.0; 3 and 3 seeds), the intervals "
        "separate (higher).",
        "ForgER on QR-DQN against ForgER: final-return IQM 310.0 against 210.0 (+100.0; 3 and 3 seeds), the intervals "
        "separate (higher).",
        "ForgER against DQN: final-return IQM 210.0 against 110.0 (+100.0; 3 and 3 seeds), the intervals separate "
        "(higher).",
    ]
    without_qrdqn = tables_of([r for r in runs if r["method"] != "qrdqn"])["final_return"]
    first = aggregate.learner_sentences(without_qrdqn, ("tiers", "LunarLander-v2", "lunarlander-high"))[0]
    assert first == "ForgER on QR-DQN against QR-DQN: not measured yet (`qrdqn` not run yet)."


def test_report_learners_section(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    results, out = tmp_path / "results" / "paper", tmp_path / "out"
    fixture = _learner_fixture()
    write_runs(results, fixture["paper"])
    out.mkdir()
    args = ["--results", str(results), "--out", str(out), "--reps", "200", "--backend", "numpy"]
    assert _report_module().main(args) == 0
    section = (out / "REPORT.md").read_text().split("## A second learner: ForgER on QR-DQN (`learners`)")[1]
    assert section.split("##")[0].strip().endswith("No runs yet.")  # no learners folder beside the results yet

    write_runs(tmp_path / "results" / "learners", fixture["learners"])  # found beside --results by default
    assert _report_module().main(args) == 0
    section = (out / "REPORT.md").read_text().split("## A second learner: ForgER on QR-DQN (`learners`)")[1]
    section = section.split("\n## ")[0]
    assert "### LunarLander-v2, high demos" in section and "low demos" not in section
    assert re.search(r"\| forger-qrdqn \(`forger-qrdqn`\) \| 3 \| 310\.0 \[", section)
    assert re.search(r"\| qrdqn \(`qrdqn`\) \(no demos\) \| 3 \| 60\.0 \[", section)
    assert re.search(r"\| ForgER \(linear\) \(`forger`\) \| 3 \| 210\.0 \[", section)
    assert "DQfD" not in section and "- ForgER on QR-DQN against QR-DQN: final-return IQM 310.0 against 60.0" in section
    image = re.search(r"!\[LunarLander-v2, high demos, second learner\]\(([^)]+)\)", section)
    assert image is not None and (out / image.group(1)).resolve().is_file()
    assert (out / image.group(1)).resolve().parent == (tmp_path / "results" / "learners" / "plots").resolve()
    summary = json.loads((results / "summary.json").read_text())
    assert summary["learners_results"] == str(tmp_path / "results" / "learners")


# ---------------------------------------------------------------------------------------------------------------
# The smooth margin against the hard max
# ---------------------------------------------------------------------------------------------------------------


def _margin_fixture() -> Dict[str, List[Dict[str, Any]]]:
    smooth = [make_run("forger", s, 300.0 + 10 * s, agreement=0.9) for s in range(3)]
    hard = [make_run("forger", s, 100.0 + 10 * s, loss=V2_LOSS, agreement=0.6) for s in range(3)]
    hard += [make_run("dqfd", s, 200.0 + s, loss=V2_LOSS) for s in range(3)]
    hard += [make_run("forger", 3, 900.0, loss=V1), make_run("forger", 4, 900.0)]  # neither is the hard max of v2
    return {"smooth": smooth, "hard": hard}


def test_margin_comparison_sets_the_hard_max_beside_the_smooth_margin() -> None:
    fixture = _margin_fixture()
    rows = aggregate.margin_comparison(
        tables_of(fixture["smooth"])["final_return"], fixture["hard"], reps=REPS, backend="numpy"
    )
    assert [(r["demos"], r["method"]) for r in rows] == [
        (f"lunarlander-{tier}", method) for tier in ("high", "medium", "low") for method in ("forger", "dqfd")
    ]
    forger, dqfd = rows[0], rows[1]
    # three seeds: the IQM is the mean; make_run's curves start 100 below the final return
    assert (forger["hard"]["n_seeds"], forger["hard"]["iqm"], forger["hard"]["first_return"]) == (3, 110.0, 10.0)
    assert forger["hard"]["agreement"] == pytest.approx(0.6) and forger["smooth"]["agreement"] == pytest.approx(0.9)
    assert (forger["smooth"]["iqm"], forger["smooth"]["first_return"]) == (310.0, 210.0)
    assert forger["comparison"] == "the intervals separate (higher)"
    assert dqfd["hard"]["iqm"] == pytest.approx(201.0) and dqfd["smooth"] is None and dqfd["comparison"] is None
    assert rows[2]["hard"] is None and rows[2]["smooth"] is None


def test_report_sets_the_hard_max_beside_the_smooth_margin(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    results, out = tmp_path / "results" / "paper", tmp_path / "out"
    fixture = _margin_fixture()
    write_runs(results, fixture["smooth"])
    write_runs(tmp_path / "results" / "paper-loss2", fixture["hard"])  # found beside --results by default
    out.mkdir()
    assert _report_module().main(["--results", str(results), "--out", str(out), "--reps", "200", "--backend", "numpy"]) == 0
    report = (out / "REPORT.md").read_text()
    assert "### The smooth margin against the hard max (LunarLander tiers)" in report
    assert f"their run files kept in `{tmp_path / 'results' / 'paper-loss2'}`" in report
    assert re.search(r"\| high \| `forger` \| 3 \| 110\.0 \[.*\] \| 60\.0% \| 10\.0 \| 3 \| 310\.0 \[.*\] \| 90\.0% \| "
                     r"210\.0 \| the intervals separate \(higher\) \|", report)  # fmt: skip
    assert "| high | `dqfd` | 3 | 201.0 [" in report and "| 0 | not run yet | — | — | not compared yet |" in report
    summary = json.loads((results / "summary.json").read_text())
    assert summary["hard_margin_results"] == str(tmp_path / "results" / "paper-loss2")
    assert len(summary["margin_comparison"]) == 6
