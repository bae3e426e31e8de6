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

from sb3_forger.benchmark import aggregate
from sb3_forger.benchmark.aggregate import (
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
) -> Dict[str, Any]:
    """A run file's content; its curve rises linearly to ``final`` unless ``curve_means`` is given."""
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
    demos = None if method == "dqn" else demos
    return {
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
    runs += [{**run, "spec": {"eval_freq": 1000, "eval_episodes": 5, "budget": 3000}} for run in classic]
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
    assert "## Seeds per cell" in report and "| tiers | LunarLander-v2 | — | `dqn` | 0, 1 | 2 |" in report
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
