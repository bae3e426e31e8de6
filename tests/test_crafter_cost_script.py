"""benchmarks/crafter_cost.py: both observations are measured on the same work, and the ratios are theirs."""

import dataclasses

import pytest
from benchmark_scripts import load_benchmark_script

pytest.importorskip("crafter")


@pytest.mark.slow
def test_costs_of_both_observations_and_their_ratios():
    script = load_benchmark_script("crafter_cost")
    settings = dataclasses.replace(
        script.QUICK, reps=2, env_steps=20, online_steps=8, imitating_steps=4, demo_max_steps=20, episode_steps=30
    )
    report = script.measure(settings)
    keys = {"env_step_ms", "online_step_ms", "imitating_step_ms"}
    for name in ("pixels", "symbolic"):
        assert set(report[name]) == keys and all(report[name][key] > 0 for key in keys)
        assert all(len(values) == 2 for values in report["repetitions"][name].values())
    # the ratio is the median of the per-repetition ratios (of two: their mean), not a ratio of medians
    for key in keys:
        pixels, symbolic = report["repetitions"]["pixels"][key], report["repetitions"]["symbolic"][key]
        expected = (pixels[0] / symbolic[0] + pixels[1] / symbolic[1]) / 2
        assert report["pixels_over_symbolic"][key] == pytest.approx(expected)
    # the models were built on the two ids, with the benchmark's networks
    assert script.OBSERVATIONS == {
        "pixels": "sb3_forger/CrafterObtainDiamond-v0",
        "symbolic": "sb3_forger/CrafterSymbolicObtainDiamond-v0",
    }
