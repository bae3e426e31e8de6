"""benchmarks/run_cost.py: the estimate of a grid run from its timed parts, on a tiny CartPole measurement."""

import json
import time

import pytest
import torch as th
from benchmark_scripts import load_benchmark_script


@pytest.fixture(scope="module")
def script():
    return load_benchmark_script("run_cost")


def test_estimate_is_the_cell_counts_times_the_timed_costs(script, tmp_path):
    pytest.importorskip("yaml")  # the zoo hyperparameter files
    out = tmp_path / "run_cost.json"
    out.write_text(json.dumps({"Acrobot-v1": {"kept": True}}))  # other envs' results stay
    threads = th.get_num_threads()
    try:
        argv = ["--env", "CartPole-v1", "--pretrain-steps", "3", "--env-steps", "20", "--eval-steps", "2"]
        assert script.main(argv + ["--out", str(out), "--data-dir", str(tmp_path / "demos")]) == 0
    finally:
        th.set_num_threads(threads)  # the script runs on one thread
    results = json.loads(out.read_text())
    assert results["Acrobot-v1"] == {"kept": True}
    cost = results["CartPole-v1"]
    # the paper grid's CartPole cell: 20,000 env steps, evaluations every 2,000 (11 points), a 500-step time limit;
    # zoo_hyperparams/forger_dqn.yml: 2,000 imitating steps
    assert cost["cell"] == {"demos": "cartpole-high", "budget": 20_000, "eval_freq": 2_000, "eval_episodes": 10}
    assert (cost["pretrain_steps"], cost["evaluation_points"], cost["time_limit"]) == (2_000, 11, 500)
    minutes = cost["estimate_minutes"]
    assert minutes["pretrain"] == pytest.approx(2_000 * cost["ms_per_pretrain_step"] / 60e3)
    assert minutes["forging"] == pytest.approx(20_000 * cost["ms_per_env_step_of_learn"] / 60e3)
    assert minutes["evaluation_upper_bound"] == pytest.approx(11 * 500 * cost["ms_per_evaluation_step"] / 60e3)
    assert cost["estimate_total_minutes"] == pytest.approx(sum(minutes.values()))
    wall = cost["estimate_minutes_wall"]
    assert wall["pretrain"] == pytest.approx(2_000 * cost["wall_ms_per_pretrain_step"] / 60e3)
    assert wall["forging"] == pytest.approx(20_000 * cost["wall_ms_per_env_step_of_learn"] / 60e3)
    assert wall["evaluation_upper_bound"] == pytest.approx(11 * 500 * cost["wall_ms_per_evaluation_step"] / 60e3)
    assert cost["estimate_total_minutes_wall"] == pytest.approx(sum(wall.values()))


def test_cpu_time_leaves_out_what_the_process_waits_for(script):
    # sleeping takes wall-clock time and next to no CPU time: the two clocks must not be swapped or mixed
    cpu, wall = script.seconds_per_unit(lambda: time.sleep(0.2), units=4)
    assert wall >= 0.05
    assert cpu < 0.01


def test_unknown_env_is_refused_before_any_work(script, capsys):
    with pytest.raises(SystemExit):
        script.main(["--env", "CartPole-v0"])
    assert "no forger cell on 'CartPole-v0': choose one of" in capsys.readouterr().err
