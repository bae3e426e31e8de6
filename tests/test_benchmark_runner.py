import json
import math
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from concurrent.futures import Future
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from benchmark_fakes import dying_execute, fake_execute, sigterm_ignoring_execute, sleeping_execute
from harness.grids import GRIDS, Cell, RunSpec, grid_runs
from harness.methods import METHODS, EvaluationCurve, forger_hyperparams, learner_class, make_env_fn
from harness.runner import RUN_FORMAT, _LocalPool, execute_run, grid_status, run_grid, run_path

yaml = pytest.importorskip("yaml")
ZOO_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "zoo_hyperparams")


def quiet(_line: str) -> None:
    pass


def test_runs_are_ordered_seed_by_seed_and_filtered():
    runs = grid_runs("paper", [0, 1], experiments=["classic"], methods=["forger", "dqn"])
    cells_per_seed = len(runs) // 2
    assert [run.seed for run in runs] == [0] * cells_per_seed + [1] * cells_per_seed
    # per env: dqn once, forger once per demonstration tier (high and low)
    assert cells_per_seed == 3 * (1 + 2)
    assert runs[0].run_id == "classic/CartPole-v1/no-demos/dqn/seed0"
    assert {run.cell.method for run in runs} == {"forger", "dqn"}


def test_paper_grid_has_the_papers_comparisons():
    cells = GRIDS["paper"]
    tiers = {(cell.demos, cell.method) for cell in cells if cell.experiment == "tiers"}
    for demos in ("lunarlander-high", "lunarlander-medium", "lunarlander-low"):
        for method in ("forger", "forger-d500", "forger-d2500", "forget-at-once", "constant-0.5", "dqfd", "sqil", "bc"):
            assert (demos, method) in tiers
    assert (None, "dqn") in tiers
    discretization = {(cell.env, cell.method) for cell in cells if cell.experiment == "discretization"}
    assert ("sb3_forger/CarRacingDiscretized-v0", "gail") in discretization
    # one budget and one evaluation protocol per environment, for every method
    for env in {cell.env for cell in cells}:
        assert len({(cell.budget, cell.eval_freq, cell.eval_episodes) for cell in cells if cell.env == env}) == 1
    assert all(cell.eval_episodes >= 10 for cell in cells)


def test_demos_filter_keeps_methods_without_demos_by_the_name_none():
    runs = grid_runs("paper", [0], demos=["lunarlander-high", "none"])
    # the high tier's 8 methods; DQN and ForgERDQN without demonstrations of the tier ablation and of the 3 classic envs
    assert len(runs) == 8 + 2 + 2 * 3
    assert {run.cell.demos for run in runs} == {"lunarlander-high", None}
    with pytest.raises(ValueError, match="no demos \\['lunarlander-best'\\]"):
        grid_runs("paper", [0], demos=["lunarlander-best"])


def test_unknown_filters_are_rejected():
    with pytest.raises(ValueError, match="no method \\['forgr'\\]"):
        grid_runs("paper", [0], methods=["forgr"])
    with pytest.raises(ValueError, match="Unknown grid 'papr'"):
        grid_runs("papr", [0])


def test_a_methods_learner_names_its_forger_class_and_an_unknown_one_is_refused():
    from sb3_forger import ForgERDQN
    from sb3_forger.qrdqn import ForgERQRDQN

    assert learner_class("dqn") is ForgERDQN and learner_class("qrdqn") is ForgERQRDQN
    assert {METHODS[name].learner for name in ("forger", "dqfd", "forger-qrdqn")} == {"dqn", "qrdqn"}
    with pytest.raises(ValueError, match="Unknown ForgER learner 'ppo': choose from dqn, qrdqn"):
        learner_class("ppo")


def test_methods_read_the_zoo_entry_and_apply_their_overrides():
    with open(os.path.join(ZOO_DIR, "forger_dqn.yml")) as file:
        entry = yaml.safe_load(file)["LunarLander-v2"]
    forger = forger_hyperparams("LunarLander-v2")
    assert forger["demo_ratio"] == entry["demo_ratio"] and forger["learning_rate"] == entry["learning_rate"]
    assert forger["policy_kwargs"] == {"net_arch": [256, 256]}  # the yaml's string, read as a dict
    assert "n_timesteps" not in forger
    dqfd = forger_hyperparams("LunarLander-v2", METHODS["dqfd"].overrides)
    assert dqfd["buffer_mode"] == "dqfd" and "demo_ratio" not in dqfd
    assert forger_hyperparams("LunarLander-v2", METHODS["forger-d2500"].overrides)["demo_ratio"] == "linear(2500)"
    with pytest.raises(ValueError, match="no entry for 'Pong-v5'"):
        forger_hyperparams("Pong-v5")


class ChannelLastImages(gym.Env):
    """A channel-last image env like CarRacing: 40x40 RGB frames of random noise, 8 steps an episode."""

    observation_space = gym.spaces.Box(0, 255, (40, 40, 3), np.uint8)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: Any = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.integers(0, 256, (40, 40, 3), dtype=np.uint8), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        return self.np_random.integers(0, 256, (40, 40, 3), dtype=np.uint8), 0.0, self.t >= 8, False, {}


def test_gail_trains_on_channel_last_images(tmp_path):
    pytest.importorskip("imitation")
    from harness.methods import gail_trainer

    from sb3_forger.demonstrations import save_demonstrations_npz
    from sb3_forger.experts.rollouts import collect_episodes

    episodes = collect_episodes(ChannelLastImages(), lambda obs: int(obs[0, 0, 0] > 127), 4, seed=0)
    assert episodes[0].obs.shape[1:] == (40, 40, 3)
    save_demonstrations_npz(episodes, tmp_path / "d.npz")
    settings = {"n_envs": 2, "n_steps": 32, "batch_size": 16, "n_epochs": 1, "learning_rate": 3e-4, "demo_batch_size": 16}
    trainer = gail_trainer([ChannelLastImages] * 2, str(tmp_path / "d.npz"), "CnnPolicy", 0, settings)
    assert trainer.venv.observation_space.shape == (3, 40, 40)
    # the discriminator's batches mix demonstrations and PPO's rollouts: both must be channel-first
    trainer.train(64)
    assert trainer.gen_algo.num_timesteps >= 64
    predicted, _ = trainer.gen_algo.predict(np.stack([ChannelLastImages.observation_space.sample()] * 3), deterministic=True)
    assert predicted.shape == (3,)
    trainer.venv.close()


def test_sqil_trains_on_channel_last_images(tmp_path):
    pytest.importorskip("imitation")
    from harness.methods import _trajectories, sb3_image_layout
    from imitation.algorithms.sqil import SQIL
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_forger.demonstrations import save_demonstrations_npz
    from sb3_forger.experts.rollouts import collect_episodes

    save_demonstrations_npz(collect_episodes(ChannelLastImages(), lambda obs: 0, 4, seed=0), tmp_path / "d.npz")
    venv = sb3_image_layout(DummyVecEnv([ChannelLastImages]))
    assert venv.observation_space.shape == (3, 40, 40)
    demonstrations = _trajectories(str(tmp_path / "d.npz"), venv.observation_space)
    assert demonstrations[0].obs.shape == (9, 3, 40, 40)
    rl_kwargs = dict(buffer_size=200, learning_starts=10, batch_size=8, seed=0)
    sqil = SQIL(venv=venv, demonstrations=demonstrations, policy="CnnPolicy", rl_kwargs=rl_kwargs)
    sqil.train(total_timesteps=40)  # gradient steps on batches of demonstrations and of the env's own frames
    assert sqil.policy.predict(np.stack([ChannelLastImages.observation_space.sample()] * 2))[0].shape == (2,)
    # a non-image env is left as it is
    plain = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    assert sb3_image_layout(plain) is plain


def test_bc_trains_on_channel_last_images_as_sb3_models_see_them(tmp_path):
    pytest.importorskip("imitation")
    from harness.methods import _bc_policy, _trajectories
    from imitation.algorithms.bc import BC
    from imitation.data import rollout
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_forger.demonstrations import Episode, save_demonstrations_npz

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (9, 40, 40, 3), dtype=np.uint8)
    actions = (frames[:-1, 0, 0, 0] > 127).astype(np.int64)
    save_demonstrations_npz([Episode(obs=frames, acts=actions, rews=np.zeros(8), terminated=True)], tmp_path / "d.npz")
    policy = _bc_policy(DummyVecEnv([ChannelLastImages]), {"policy": "CnnPolicy"})
    assert policy.observation_space.shape == (3, 40, 40)  # SB3's VecTransposeImage layout
    transitions = rollout.flatten_trajectories(_trajectories(str(tmp_path / "d.npz"), policy.observation_space))
    np.testing.assert_array_equal(transitions.obs, np.transpose(frames[:-1], (0, 3, 1, 2)))
    bc = BC(
        observation_space=policy.observation_space,
        action_space=ChannelLastImages.action_space,
        rng=np.random.default_rng(0),
        policy=policy,
        demonstrations=transitions,
        batch_size=8,
    )
    bc.train(n_batches=2)
    # the evaluation env's channel-last frames go through SB3's predict, which transposes them
    predicted, _ = bc.policy.predict(frames[:4], deterministic=True)
    assert predicted.shape == (4,) and set(predicted.tolist()) <= {0, 1}


def test_evaluation_replays_the_same_seeded_episodes():
    class AlwaysLeft:
        def predict(self, obs, state=None, episode_start=None, deterministic=False):
            return np.zeros(len(obs), dtype=np.int64), None

    curve = EvaluationCurve("CartPole-v1", n_episodes=3, seed=2)
    curve.evaluate(AlwaysLeft(), 0)
    curve.evaluate(AlwaysLeft(), 10)
    # the same episodes, played by hand
    expected = []
    for i in range(3):
        env = make_env_fn("CartPole-v1")()
        env.reset(seed=curve.first_seed + i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(0)
            total += reward
            done = terminated or truncated
        expected.append(total)
    # returns are listed in the order the episodes ended
    assert sorted(curve.points[0]["returns"]) == sorted(expected) == sorted(curve.points[1]["returns"])
    assert curve.points[1]["timesteps"] == 10 and curve.points[1]["mean"] == pytest.approx(np.mean(expected))


def spec(method: str, seed: int, budget: int = 600) -> RunSpec:
    return RunSpec("test", Cell("smoke", "CartPole-v1", "cartpole-low", method, budget, 300), seed)


def test_resume_skips_finished_runs_and_reruns_nothing_twice(tmp_path):
    specs = [spec("forger", 0), spec("dqfd", 0), spec("forger", 1), spec("dqfd", 1)]
    written, failed = run_grid(specs, str(tmp_path), workers=2, progress_bar=False, log=quiet, execute=fake_execute)
    # dqfd seed 1 fails on purpose: reported, no file, the others written
    assert [run_id for run_id, _ in failed] == [specs[3].run_id] and "on purpose" in failed[0][1]
    assert sorted(written) == sorted(run_path(str(tmp_path), s) for s in specs[:3])
    with open(run_path(str(tmp_path), specs[2])) as file:
        assert json.load(file)["final_return"] == 100.0 + 6.0
    status = grid_status(specs, str(tmp_path))
    assert status.done == specs[:3] and status.todo == [specs[3]] and status.stale == []
    # a second pass only retries the failed run
    written, failed = run_grid(specs, str(tmp_path), workers=1, progress_bar=False, log=quiet, execute=fake_execute)
    assert written == [] and len(failed) == 1
    assert not [name for _, _, names in os.walk(tmp_path) for name in names if name.endswith(".partial")]


def test_a_run_whose_process_dies_fails_alone_and_no_process_is_left(tmp_path):
    specs = [spec("forger", 0), spec("forger", 1), spec("forger", 2)]
    written, failed = run_grid(specs, str(tmp_path), workers=2, progress_bar=False, log=quiet, execute=dying_execute)
    assert [run_id for run_id, _ in failed] == [specs[1].run_id] and "exit code 3" in failed[0][1]
    assert sorted(written) == sorted(run_path(str(tmp_path), s) for s in (specs[0], specs[2]))
    assert multiprocessing.active_children() == []


def test_shutdown_stops_the_runs_still_going():
    pool = _LocalPool()
    future = pool.submit(sleeping_execute, spec("forger", 0), None)
    time.sleep(1.0)
    start = time.time()
    pool.shutdown()
    assert time.time() - start < 20  # not the run's 60 s
    with pytest.raises(RuntimeError, match="without sending a result"):
        future.result(timeout=20)
    assert multiprocessing.active_children() == []


def test_the_interpreter_exits_after_a_parallel_grid(tmp_path):
    # ProcessPoolExecutor(max_tasks_per_child=1) could leave a worker that hangs the interpreter's exit on Python 3.11
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {tests_dir!r})
        from benchmark_fakes import fake_execute
        from harness.grids import Cell, RunSpec
        from harness.runner import run_grid
        if __name__ == "__main__":
            specs = [RunSpec("test", Cell("smoke", "CartPole-v1", "cartpole-low", "forger", 600, 300), s) for s in range(4)]
            results = {str(tmp_path)!r}
            written, failed = run_grid(specs, results, workers=2, progress_bar=False, log=print, execute=fake_execute)
            print("written", len(written), "failed", len(failed))
        """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "written 4 failed 0" in done.stdout


def test_a_changed_grid_stops_before_running(tmp_path):
    run_grid([spec("forger", 0)], str(tmp_path), workers=1, progress_bar=False, log=quiet, execute=fake_execute)
    changed = spec("forger", 0, budget=900)  # same run id, another budget
    with pytest.raises(ValueError, match="(?s)hold another spec.*--rerun-stale"):
        run_grid([changed], str(tmp_path), workers=1, progress_bar=False, log=quiet, execute=fake_execute)
    written, _ = run_grid([changed], str(tmp_path), rerun_stale=True, progress_bar=False, log=quiet, execute=fake_execute)
    with open(written[0]) as file:
        assert json.load(file)["final_return"] == 9.0


def test_a_corrupted_run_file_is_run_again(tmp_path):
    path = run_path(str(tmp_path), spec("forger", 0))
    os.makedirs(os.path.dirname(path))
    with open(path, "w") as file:
        file.write('{"format": "sb3_forger.benchmark.run/1", "run')
    assert grid_status([spec("forger", 0)], str(tmp_path)).todo == [spec("forger", 0)]


def test_a_real_run_records_its_curve(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_FORGER_DATA", str(tmp_path / "data"))
    run = RunSpec("test", Cell("smoke", "CartPole-v1", "cartpole-low", "forger", 400, 200, 2, (("pretrain_steps", 50),)), 0)
    record = execute_run(run)
    assert record["format"] == RUN_FORMAT and record["spec"] == json.loads(json.dumps(run.to_dict()))
    assert [point["timesteps"] for point in record["curve"]] == [0, 200, 400]
    assert all(len(point["returns"]) == 2 for point in record["curve"])
    assert record["final_return"] == record["curve"][-1]["mean"]
    assert record["mean_curve_return"] == pytest.approx(np.mean([point["mean"] for point in record["curve"]]))
    assert record["config"]["pretrain_steps"] == 50 and record["config"]["demo_ratio"] == "linear(30)"
    assert record["demo_return"]["n_episodes"] == 20


@pytest.mark.slow
def test_ray_runs_a_tiny_grid(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    # Ray's workers inherit the environment of the local instance: let them import the fakes module
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [tests_dir, os.environ.get("PYTHONPATH")])))
    specs = [spec("forger", 0), spec("forger", 1)]
    written, failed = run_grid(
        specs, str(tmp_path), ray_address="local", ray_num_cpus=2, progress_bar=False, log=quiet, execute=fake_execute
    )
    assert failed == [] and len(written) == 2
    assert grid_status(specs, str(tmp_path)).done == specs


def test_measurement_file_holds_the_header_and_every_measurement_so_far(tmp_path):
    from harness.runner import MeasurementFile

    path = tmp_path / "deep" / "measurements.json"
    results = MeasurementFile(str(path), {"seed": 3, "settings": {"budget": 10}})
    assert not path.exists()  # nothing measured, nothing written
    results.add({"steps": 1000, "agreement": 0.25})
    assert json.loads(path.read_text()) == {
        "seed": 3,
        "settings": {"budget": 10},
        "measurements": [{"steps": 1000, "agreement": 0.25}],
    }
    results.add({"steps": 2000, "agreement": 0.5})
    assert [row["steps"] for row in json.loads(path.read_text())["measurements"]] == [1000, 2000]
    assert sorted(p.name for p in path.parent.iterdir()) == ["measurements.json"]  # no temporary file left


TESTS_DIR = os.path.dirname(os.path.abspath(__file__))


def write_json(path: str, value: Any) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as file:
        json.dump(value, file)


def test_only_complete_run_files_count_as_done(tmp_path):
    results = str(tmp_path)
    specs = [spec("forger", seed) for seed in range(10)]
    complete = [fake_execute(s) for s in specs]
    other_spec = spec("forger", 0, budget=900).to_dict()
    files = {
        0: complete[0],  # what a finished run writes
        1: {"format": RUN_FORMAT, "spec": specs[1].to_dict()},  # only the header
        2: {**complete[2], "curve": []},
        3: {key: value for key, value in complete[3].items() if key != "curve"},
        4: {key: value for key, value in complete[4].items() if key != "final_return"},
        5: None,  # valid JSON, no record
        6: {**complete[6], "spec": other_spec},  # a finished run of another grid
        7: {"format": RUN_FORMAT, "spec": other_spec},  # another spec, but no result to lose
        8: {**complete[8], "format": "sb3_forger.benchmark.run/0"},
        9: {**complete[9], "final_return": math.nan},  # the report cannot use it either
    }
    for seed, value in files.items():
        write_json(run_path(results, specs[seed]), value)
    status = grid_status(specs, results)
    assert status.done == [specs[0]]
    assert status.todo == [specs[seed] for seed in (1, 2, 3, 4, 5, 7, 9)]
    assert status.stale == [specs[6], specs[8]]
    # incomplete files are rewritten, without the stale check stopping the grid
    written, failed = run_grid(
        [specs[0], specs[1], specs[7]], results, workers=2, progress_bar=False, log=quiet, execute=fake_execute
    )
    assert failed == [] and sorted(written) == sorted(run_path(results, specs[seed]) for seed in (1, 7))
    with open(run_path(results, specs[7])) as file:
        assert json.load(file)["final_return"] == 700.0 + 6.0
    assert grid_status([specs[0], specs[1], specs[7]], results).done == [specs[0], specs[1], specs[7]]


def test_runs_of_imitating_methods_need_their_agreement_after_imitation(tmp_path):
    results = str(tmp_path)
    forger, bc, dqn = spec("forger", 0), spec("bc", 0), RunSpec("test", Cell("smoke", "CartPole-v1", None, "dqn", 600, 300), 0)
    # files written before the agreement was measured: the ForgER and BC runs are run again, DQN's is done
    for run in (forger, bc, dqn):
        record = fake_execute(run)
        record.pop("agreement_after_imitation", None)
        write_json(run_path(results, run), record)
    status = grid_status([forger, bc, dqn], results)
    assert status.done == [dqn] and status.todo == [forger, bc] and status.stale == []
    write_json(run_path(results, forger), {**fake_execute(forger), "agreement_after_imitation": math.nan})
    assert forger in grid_status([forger], results).todo
    write_json(run_path(results, forger), fake_execute(forger))
    assert grid_status([forger], results).done == [forger]


def test_a_run_of_another_spec_kind_needs_a_final_return_but_no_curve(tmp_path):
    # the Crafter runs are scored on evaluation episodes: their records have no curve
    class EpisodeRunSpec:
        run_id = "main/dqn/seed0"

        def to_dict(self) -> Any:
            return {"grid": "episodes", "seed": 0}

    run = EpisodeRunSpec()
    path = run_path(str(tmp_path), run)  # type: ignore[arg-type]
    write_json(path, {"format": RUN_FORMAT, "spec": run.to_dict(), "final_return": 2.5, "episodes": [{"return": 2.5}]})
    assert grid_status([run], str(tmp_path)).done == [run]  # type: ignore[list-item]
    write_json(path, {"format": RUN_FORMAT, "spec": run.to_dict(), "episodes": []})
    assert grid_status([run], str(tmp_path)).todo == [run]  # type: ignore[list-item]


def is_running(pid: int) -> bool:
    """Whether the process exists and has not ended (an ended one can linger as a zombie until its parent reaps it)."""
    try:
        with open(f"/proc/{pid}/stat") as file:
            return file.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the process itself
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def wait_until(condition: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"after {timeout} s: {what}")
        time.sleep(0.1)


def read_pid(path: str, timeout: float = 180) -> int:
    wait_until(lambda: os.path.exists(path), timeout, f"no {path}")
    with open(path) as file:
        return int(file.read())


def start_driver(results: str, pids: str, seeds: Any, workers: int, log: str = "print") -> subprocess.Popen:
    """
    A process driving a grid of ``pid_recording_execute`` runs (seed 0 finishes at once, the others take a minute).
    Its output goes to ``<pids>/out`` and ``<pids>/err``: files, not pipes, which a run outliving it would hold open.
    """
    os.makedirs(pids, exist_ok=True)
    script = textwrap.dedent(f"""
        import os
        import signal
        import sys
        sys.path.insert(0, {TESTS_DIR!r})
        from benchmark_fakes import pid_recording_execute
        from harness.grids import Cell, RunSpec
        from harness.runner import run_grid

        def log_and_stop(line):
            # a SIGTERM that arrives while the driver writes its progress, not while it waits
            print(line, flush=True)
            if line.startswith("[1/"):
                os.kill(os.getpid(), signal.SIGTERM)
                with open(os.path.join({pids!r}, "step-finished"), "w") as file:
                    file.write("the step went on after the signal")

        if __name__ == "__main__":
            cell = Cell("smoke", "CartPole-v1", "cartpole-low", "forger", 600, 300)
            specs = [RunSpec("test", cell, seed) for seed in {list(seeds)!r}]
            run_grid(specs, {results!r}, workers={workers}, data_dir={pids!r}, progress_bar=False, log={log},
                     execute=pid_recording_execute)
            print("grid finished", flush=True)
        """)
    with open(os.path.join(pids, "out"), "w") as out, open(os.path.join(pids, "err"), "w") as err:
        return subprocess.Popen([sys.executable, "-c", script], stdout=out, stderr=err)


def driver_output(pids: str) -> Any:
    with open(os.path.join(pids, "out")) as out, open(os.path.join(pids, "err")) as err:
        return out.read(), err.read()


def kill_if_running(pids: Any) -> None:
    for pid in pids:
        if is_running(pid):
            os.kill(pid, signal.SIGKILL)


def test_a_run_dies_with_its_driver_killed_by_sigkill(tmp_path):
    results, pids = str(tmp_path / "results"), str(tmp_path / "pids")
    driver = start_driver(results, pids, seeds=[1], workers=1)
    worker = None
    try:
        worker = read_pid(os.path.join(pids, "seed1.pid"))
        assert is_running(worker)
        driver.kill()
        driver.wait(timeout=60)
        wait_until(lambda: not is_running(worker), 10, f"the run's process {worker} outlived its killed driver")
    finally:
        driver.kill()
        driver.wait(timeout=60)
        if worker is not None:
            kill_if_running([worker])
    assert not os.path.exists(run_path(results, spec("forger", 1)))


def test_the_watchdog_ends_a_process_whose_parent_died(tmp_path):
    # the fallback where PR_SET_PDEATHSIG does not exist: a parent starts a child that watches it, then is killed
    pid_file = str(tmp_path / "child.pid")
    child = textwrap.dedent(f"""
        import os
        import time
        from harness.runner import _watch_parent
        _watch_parent(os.getppid(), poll_seconds=0.1)
        with open({pid_file!r} + ".tmp", "w") as file:
            file.write(str(os.getpid()))
        os.replace({pid_file!r} + ".tmp", {pid_file!r})
        time.sleep(60)
        """)
    parent_script = f"import subprocess, sys, time\nsubprocess.Popen([sys.executable, '-c', {child!r}])\ntime.sleep(120)\n"
    parent = subprocess.Popen([sys.executable, "-c", parent_script])
    watched = None
    try:
        watched = read_pid(pid_file)
        assert is_running(watched)
        parent.kill()
        parent.wait(timeout=60)
        wait_until(lambda: not is_running(watched), 10, f"process {watched} outlived its killed parent")
    finally:
        parent.kill()
        parent.wait(timeout=60)
        if watched is not None:
            kill_if_running([watched])


def test_a_run_whose_driver_is_gone_before_it_starts_ends_at_once():
    # the driver can die while a run's process still imports: arming PR_SET_PDEATHSIG then would be too late
    script = "import os\nfrom harness.runner import _die_with_parent\n"
    script += "_die_with_parent(os.getppid() + 100000)\nprint('still running')\n"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "still running" not in done.stdout and "Traceback" not in done.stderr, done.stderr


def test_sigterm_stops_the_driver_and_its_runs_and_keeps_the_files_written(tmp_path):
    results, pids = str(tmp_path / "results"), str(tmp_path / "pids")
    earlier = run_path(results, spec("forger", 3))  # the file of a previous call
    write_json(earlier, fake_execute(spec("forger", 3)))
    with open(earlier, "rb") as file:
        earlier_bytes = file.read()
    driver = start_driver(results, pids, seeds=[0, 1, 2, 3], workers=2)
    workers = []
    try:
        # seed 0 finishes at once and is written; seeds 1 and 2 are running
        workers = [read_pid(os.path.join(pids, f"seed{seed}.pid")) for seed in (1, 2)]
        first = run_path(results, spec("forger", 0))
        wait_until(lambda: os.path.exists(first), 60, "seed 0 was not written")
        with open(first, "rb") as file:
            first_bytes = file.read()
        driver.send_signal(signal.SIGTERM)
        driver.wait(timeout=60)
        out, err = driver_output(pids)
        assert driver.returncode == 128 + signal.SIGTERM, (out, err)
        wait_until(lambda: not any(is_running(pid) for pid in workers), 5, "a run outlived its terminated driver")
    finally:
        driver.kill()
        driver.wait(timeout=60)
        kill_if_running(workers)
    assert "grid finished" not in out
    assert "stopped by SIGTERM: 2 runs in flight were terminated" in err
    assert spec("forger", 1).run_id in err and spec("forger", 2).run_id in err
    assert "the 2 run files written in" in err and "run the same command again" in err
    with open(earlier, "rb") as file:
        assert file.read() == earlier_bytes
    with open(first, "rb") as file:
        assert file.read() == first_bytes
    assert json.loads(first_bytes)["final_return"] == 6.0
    specs = [spec("forger", seed) for seed in range(4)]
    status = grid_status(specs, results)
    assert status.done == [specs[0], specs[3]] and status.todo == [specs[1], specs[2]]
    assert sorted(os.listdir(os.path.dirname(first))) == ["seed0.json", "seed3.json"]  # no temporary file


def test_a_sigterm_during_a_step_lets_the_step_finish_then_stops(tmp_path):
    results, pids = str(tmp_path / "results"), str(tmp_path / "pids")
    driver = start_driver(results, pids, seeds=[0, 1, 2], workers=2, log="log_and_stop")
    try:
        driver.wait(timeout=180)
    finally:
        driver.kill()
        driver.wait(timeout=60)
    out, err = driver_output(pids)
    assert driver.returncode == 128 + signal.SIGTERM, (out, err)
    assert os.path.exists(os.path.join(pids, "step-finished"))  # the handler did not cut the step short
    assert "stopped by SIGTERM: 1 runs in flight" in err and "grid finished" not in out
    started = [name for name in os.listdir(pids) if name.endswith(".pid")]
    kill_if_running([read_pid(os.path.join(pids, name)) for name in started])
    assert "seed2.pid" not in started  # no run starts after the signal
    with open(run_path(results, spec("forger", 0))) as file:
        assert json.load(file)["final_return"] == 6.0
    assert grid_status([spec("forger", s) for s in range(3)], results).done == [spec("forger", 0)]


def test_a_dead_runs_exit_code_is_read_once_another_thread_has_reaped_it():
    # shutdown() and the run's collector join the same process; the one whose waitpid loses the race returns from
    # join() before the other has recorded the exit code: the collector must still report it
    class ReapedElsewhere:
        exitcode = None

        def join(self, timeout=None):
            threading.Timer(0.2, lambda: setattr(self, "exitcode", -int(signal.SIGKILL))).start()

    class ClosedPipe:
        def recv(self):
            raise EOFError

        def close(self):
            pass

    future: Future = Future()
    _LocalPool._collect(ReapedElsewhere(), ClosedPipe(), future)
    with pytest.raises(RuntimeError, match=f"exit code -{int(signal.SIGKILL)}"):
        future.result(timeout=5)


def test_shutdown_kills_a_run_that_ignores_sigterm(tmp_path):
    pool = _LocalPool()
    future = pool.submit(sigterm_ignoring_execute, spec("forger", 1), str(tmp_path))
    worker = read_pid(str(tmp_path / "seed1.pid"))
    start = time.time()
    pool.shutdown()
    assert time.time() - start < 20  # not the run's 60 s
    with pytest.raises(RuntimeError, match=f"exit code -{int(signal.SIGKILL)}"):
        future.result(timeout=20)
    assert not is_running(worker) and multiprocessing.active_children() == []


def test_the_smooth_margin_default_is_loss_version_3_and_the_hard_margin_keeps_version_2s_spec():
    from harness.methods import METHODS, loss_settings

    # what every version-2 run file holds (written before the smooth margin existed)
    version_2 = {"version": 2, "importance_weights": "buffer", "margin_normalization": "batch", "reward_scale": "auto"}
    default = loss_settings(METHODS["forger"], "LunarLander-v2")
    assert default == {**version_2, "version": 3, "margin_temperature": 0.1}  # so those runs are stale for it
    assert loss_settings(METHODS["dqfd"], "LunarLander-v2")["margin_temperature"] == 0.1
    assert loss_settings(METHODS["forger"], "LunarLander-v2", {"margin_temperature": 0.0}) == version_2
    assert loss_settings(METHODS["forger"], "LunarLander-v2", {"margin_temperature": 0.5})["margin_temperature"] == 0.5
    # the ablation's hard-margin arms stay current: their committed version-2 runs are what they ask for
    assert loss_settings(METHODS["forger-weights-fix"], "LunarLander-v2") == {**version_2, "reward_scale": 1.0}
    assert loss_settings(METHODS["forger-neither-fix"], "LunarLander-v2") == {
        "version": 2, "importance_weights": "mixture", "margin_normalization": "demo", "reward_scale": 1.0
    }  # fmt: skip
    assert loss_settings(METHODS["forger-imitation-fix"], "LunarLander-v2")["version"] == 3
    # ForgERQRDQN's version 3 also counts the margin once per quantile; counted once and with the hard max, it is the
    # version-2 loss of the learners grid's committed runs
    qrdqn = loss_settings(METHODS["forger-qrdqn"], "LunarLander-v2")
    assert qrdqn == {**version_2, "version": 3, "margin_temperature": 0.1, "margin_per_quantile": True}
    earlier = {"margin_temperature": 0.0, "margin_per_quantile": False}
    assert loss_settings(METHODS["forger-qrdqn"], "LunarLander-v2", earlier) == version_2
