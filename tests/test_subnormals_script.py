"""benchmarks/subnormals.py: its count of subnormal weights, and a tiny end-to-end run of its JSON report."""

import json

import pytest
import torch as th
from benchmark_scripts import load_benchmark_script

import sb3_forger.forger.learner as forger_learner_module
from sb3_forger import ForgERDQN


@pytest.fixture(scope="module")
def script():
    return load_benchmark_script("subnormals")


def test_counts_only_nonzero_weights_below_the_smallest_normal(script):
    model = ForgERDQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[4]), seed=0)
    weight, bias = list(model.q_net.parameters())[:2]
    with th.no_grad():
        weight.fill_(0.5)
        bias.fill_(0.0)  # zero is not subnormal
        weight[0, 0], weight[1, 1], weight[2, 2] = 1e-39, -1e-40, 1e-37  # two subnormal, one normal
    assert script.subnormal_weights(model) == 2


def test_flushing_switch_restores_the_library(script):
    flushed = forger_learner_module._subnormals_flushed
    with script.flushing("not_flushed"):
        assert forger_learner_module._subnormals_flushed is not flushed
    assert forger_learner_module._subnormals_flushed is flushed
    with script.flushing("flushed"):
        assert forger_learner_module._subnormals_flushed is flushed


def test_tiny_run_writes_paired_windows(script, tmp_path):
    pytest.importorskip("yaml")  # the zoo hyperparameter files
    out = tmp_path / "subnormals.json"
    threads = th.get_num_threads()
    try:
        assert script.main(["--windows", "3", "--steps", "4", "--out", str(out), "--data-dir", str(tmp_path / "demos")]) == 0
    finally:
        th.set_num_threads(threads)  # the script runs on one thread
    result = json.loads(out.read_text())
    arms = result["arms"]
    assert set(arms) == {"flushed", "not_flushed"}
    for arm in arms.values():
        assert len(arm["ms_per_step"]) == len(arm["subnormal_weights"]) == 3
        assert all(ms > 0 for ms in arm["ms_per_step"])
    assert arms["flushed"]["subnormal_weights"] == [0, 0, 0]
    expected = [slow / fast for slow, fast in zip(arms["not_flushed"]["ms_per_step"], arms["flushed"]["ms_per_step"])]
    assert result["slowdown_without_flushing"] == pytest.approx(expected)
    assert result["steps_per_window"] == 4 and result["env"] == "MountainCar-v0"
    with pytest.raises(SystemExit):
        script.main(["--windows", "0", "--out", str(out)])
