"""ForgERDQN in the RL Zoo: registration, the hyperparameter files, train/enjoy entry points, -optimize, default -conf."""

import argparse
import csv
import os
import re
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import optuna  # noqa: E402
import rl_zoo3  # noqa: E402
import rl_zoo3.enjoy  # noqa: E402
import rl_zoo3.exp_manager  # noqa: E402
import rl_zoo3.hyperparams_opt  # noqa: E402
import rl_zoo3.train  # noqa: E402
import rl_zoo3.utils  # noqa: E402
import yaml  # noqa: E402
from rl_zoo3.utils import get_latest_run_id  # noqa: E402

from sb3_forger import ForgERDQN, ForgERQRDQN, LinearForgetting  # noqa: E402
from sb3_forger.datasets import DATA_DIR_VARIABLE, dataset_path  # noqa: E402
from sb3_forger.demonstrations import Episode, save_demonstrations_npz  # noqa: E402
from sb3_forger.forger.schedules import parse_demo_ratio  # noqa: E402
from sb3_forger.zoo import ForgERExperimentManager, default_conf_file, register_zoo, zoo_log_name  # noqa: E402
from sb3_forger.zoo import registration as forger_zoo  # noqa: E402
from sb3_forger.zoo.enjoy import main as enjoy_main  # noqa: E402
from sb3_forger.zoo.train import main as train_main  # noqa: E402

HYPERPARAMS = Path(__file__).resolve().parent.parent / "zoo_hyperparams"
YAML_FILES = sorted(HYPERPARAMS.glob("*.yml"))
# keys in which the DQfD and fixed-ratio files may differ from forger_dqn.yml: the sampling of the demonstrations
SAMPLING_KEYS = {"demo_ratio", "buffer_mode"}
# flags of every short run: CartPole, no evaluation, one torch thread, quiet
QUICK = ["--env", "CartPole-v1", "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]


def _read(path: Path) -> dict:
    with open(path) as file:
        return yaml.safe_load(file)


def _algo_of(path: Path) -> str:
    return {"dqfd": "dqfd", "forger_qrdqn": "forger_qrdqn"}.get(path.stem, "forger_dqn")


# the ForgERQRDQN file has entries for CartPole and LunarLander only, and its networks have quantiles
DQN_FILES = [path for path in YAML_FILES if path.stem != "forger_qrdqn"]


def _box2d_available() -> bool:
    try:
        import Box2D  # noqa: F401
    except ImportError:
        return False
    return True


def _fake_episode(env_id: str, rng: np.random.Generator, length: int = 12) -> Episode:
    """A short episode of random observations and actions in the spaces of ``env_id``."""
    env = gym.make(env_id)
    env.observation_space.seed(int(rng.integers(2**31)))
    obs = np.stack([env.observation_space.sample() for _ in range(length + 1)])
    if obs.dtype != np.uint8:
        # CartPole's velocity bounds are +-3.4e38: observations that large make any Q-network diverge
        obs = np.clip(obs, -1.0, 1.0)
    acts = rng.integers(0, env.action_space.n, size=length)
    env.close()
    return Episode(obs=obs, acts=acts, rews=np.zeros(length, dtype=np.float32), terminated=False)


@pytest.fixture(scope="module")
def fake_data(tmp_path_factory):
    """A data directory with a tiny fake dataset under every name the hyperparameter files use (no recording)."""
    directory = tmp_path_factory.mktemp("fake_demonstrations")
    rng = np.random.default_rng(0)
    for entries in map(_read, YAML_FILES):
        for env_id, entry in entries.items():
            path = dataset_path(entry["demonstrations"], directory)
            if not os.path.exists(path) and (_box2d_available() or "Car" not in env_id and "Lunar" not in env_id):
                save_demonstrations_npz([_fake_episode(env_id, rng) for _ in range(2)], path)
    return directory


@pytest.fixture
def data_dir(monkeypatch, fake_data):
    monkeypatch.setenv(DATA_DIR_VARIABLE, str(fake_data))
    return fake_data


# ---------------------------------------------------------------------------- registration


def test_register_zoo_adds_both_algorithms_everywhere():
    register_zoo()
    register_zoo()  # idempotent
    for module in (rl_zoo3, rl_zoo3.utils, rl_zoo3.train, rl_zoo3.exp_manager, rl_zoo3.enjoy):
        assert module.ALGOS["forger_dqn"] is ForgERDQN
        assert module.ALGOS["dqfd"] is ForgERDQN
        assert module.ALGOS["forger_qrdqn"] is ForgERQRDQN
    for samplers in (rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER, rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER):
        assert samplers["forger_dqn"] is forger_zoo.sample_forger_dqn_params
        assert samplers["dqfd"] is forger_zoo.sample_dqfd_params
    assert rl_zoo3.train.ExperimentManager is ForgERExperimentManager
    assert rl_zoo3.ALGOS["dqn"].__name__ == "DQN"  # the zoo's own algorithms are kept


# ---------------------------------------------------------------------------- hyperparameter files


def test_the_forger_qrdqn_file_has_forger_dqns_settings_and_zoo_quantiles():
    reference, entries = _read(HYPERPARAMS / "forger_dqn.yml"), _read(HYPERPARAMS / "forger_qrdqn.yml")
    assert list(entries) == ["CartPole-v1", "LunarLander-v2"]
    zoo_qrdqn = _read(Path(rl_zoo3.__file__).parent / "hyperparams" / "qrdqn.yml")
    for env_id, entry in entries.items():
        assert {key: value for key, value in entry.items() if key != "policy_kwargs"} == {
            key: value for key, value in reference[env_id].items() if key != "policy_kwargs"
        }
        quantiles = re.search(r"n_quantiles=(\d+)", zoo_qrdqn[env_id]["policy_kwargs"]).group(1)
        assert entry["policy_kwargs"] == f"dict(net_arch=[256, 256], n_quantiles={quantiles})"


def test_hyperparameter_files_mirror_forger_dqn():
    assert {path.name for path in YAML_FILES} >= {"forger_dqn.yml", "dqfd.yml", "forger_dqn_fixed.yml"}
    reference = _read(HYPERPARAMS / "forger_dqn.yml")
    for path in DQN_FILES:
        entries = _read(path)
        assert list(entries) == list(reference), path.name
        for env_id, entry in entries.items():
            assert env_id in gym.registry, env_id
            same = {key: value for key, value in entry.items() if key not in SAMPLING_KEYS}
            assert same == {key: value for key, value in reference[env_id].items() if key not in SAMPLING_KEYS}
            if path.stem == "dqfd":
                assert entry["buffer_mode"] == "dqfd" and "demo_ratio" not in entry
            else:
                assert entry.get("buffer_mode", "forger") == "forger"
                parse_demo_ratio(entry["demo_ratio"])
    assert {entry["demo_ratio"] for entry in _read(HYPERPARAMS / "forger_dqn_fixed.yml").values()} == {"constant(0.5)"}


@pytest.mark.parametrize(
    "path, env_id",
    [(path, env_id) for path in YAML_FILES for env_id in _read(path)],
    ids=lambda value: value.name if isinstance(value, Path) else value,
)
def test_every_entry_builds_its_model(path, env_id, data_dir, tmp_path):
    if ("Lunar" in env_id or "Car" in env_id) and not _box2d_available():
        pytest.skip("needs Box2D")
    register_zoo()
    entry = _read(path)[env_id]
    manager = ForgERExperimentManager(
        argparse.Namespace(), _algo_of(path), env_id, str(tmp_path), eval_freq=-1, config=str(path)
    )
    model, saved = manager.setup_experiment()
    try:
        assert isinstance(model, ForgERQRDQN if path.stem == "forger_qrdqn" else ForgERDQN)
        assert saved == dict(sorted(entry.items()))
        assert model.buffer_mode == entry.get("buffer_mode", "forger")
        if "demo_ratio" in entry:
            assert model.demo_ratio == parse_demo_ratio(entry["demo_ratio"])
        assert (model.pretrain_steps, model.batch_size, model.n_step) == (entry["pretrain_steps"], entry["batch_size"], 10)
        assert type(model.policy) is type(model).policy_aliases[entry["policy"]]
        assert getattr(model.policy, "noisy", False) == ("noisy=True" in entry["policy_kwargs"])
        assert model.demonstrations == dataset_path(entry["demonstrations"])
        assert model.replay_buffer.num_demo_transitions == 2 * 12
    finally:
        model.env.close()


# ---------------------------------------------------------------------------- train, continue, enjoy


def test_train_then_continue_with_trained_agent(tmp_cwd, monkeypatch):
    # the demonstrations are really recorded, on first use, into an empty data directory
    monkeypatch.setenv(DATA_DIR_VARIABLE, str(tmp_cwd / "data"))
    common = [*QUICK, "--algo", "forger_dqn", "--seed", "3", "-params", "pretrain_steps:20", "batch_size:16"]
    train_main([*common, "-n", "200", "--eval-freq", "100", "--eval-episodes", "1", "--tensorboard-log", "tb"])
    assert os.path.isfile(dataset_path("cartpole-high"))
    first = tmp_cwd / "logs" / "forger_dqn" / "CartPole-v1_1"
    assert (first / "evaluations.npz").is_file() and (tmp_cwd / "tb" / "CartPole-v1" / "ForgERDQN_1").is_dir()
    model = ForgERDQN.load(first / "CartPole-v1.zip")
    assert model.demo_ratio == LinearForgetting(30)  # the file's
    assert (model.pretrain_steps, model.pretrain_steps_done, model.batch_size) == (20, 20, 16)  # -params
    assert (model.demonstrations, model.buffer_mode, model.forging_timesteps) == (dataset_path("cartpole-high"), "forger", 200)
    # the run records the default hyperparameter file it used
    args = yaml.load((first / "CartPole-v1" / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert args["conf_file"] == default_conf_file("forger_dqn")

    # continuing: the schedule keeps counting, the imitating phase is not run again, demo_ratio stays a schedule
    train_main([*common, "-n", "100", "--trained-agent", str(first / "CartPole-v1.zip")])
    model = ForgERDQN.load(tmp_cwd / "logs" / "forger_dqn" / "CartPole-v1_2" / "CartPole-v1.zip")
    assert model.demo_ratio == LinearForgetting(30)
    assert (model.pretrain_steps_done, model.forging_timesteps) == (20, 300)


def test_dqfd_from_params_and_a_namespaced_env(tmp_cwd, data_dir):
    if not _box2d_available():
        pytest.skip("needs Box2D")
    env_id = "sb3_forger/LunarLanderContinuousDiscretized-v0"
    argv = [*QUICK[2:], "--env", env_id, "--algo", "dqfd", "-n", "64", "--save-freq", "32", "-params", "pretrain_steps:4"]
    train_main([*argv, "batch_size:8"])
    name = zoo_log_name(env_id)
    assert name == "sb3_forger-LunarLanderContinuousDiscretized-v0"
    run = tmp_cwd / "logs" / "dqfd" / f"{name}_1"
    model = ForgERDQN.load(run / f"{name}.zip")
    assert (model.buffer_mode, model.batch_size, model.pretrain_steps) == ("dqfd", 8, 4)
    assert (run / "rl_model_64_steps.zip").is_file()
    # run ids keep counting with the "_" and "-" of the folder name
    assert get_latest_run_id(str(tmp_cwd / "logs" / "dqfd"), name) == 1
    enjoy_main(["--algo", "dqfd", "--env", env_id, "-f", "logs", "--no-render", "-n", "20", "--verbose", "0"])
    # the yaml key keeps its "/", the mode of the DQfD baseline is enforced
    manager = ForgERExperimentManager(argparse.Namespace(), "dqfd", env_id, "logs", hyperparams={"buffer_mode": "forger"})
    with pytest.raises(ValueError, match="buffer_mode: dqfd"):
        manager.setup_experiment()


# ---------------------------------------------------------------------------- optuna


def test_samplers_stay_in_their_ranges():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    floors = set()
    for _ in range(40):
        params = forger_zoo.sample_forger_dqn_params(study.ask(), 0, 1, {})
        assert set(params) == {
            "learning_rate",
            "batch_size",
            "target_update_interval",
            "margin",
            "n_step",
            "pretrain_steps",
            "demo_ratio",
        }
        schedule = parse_demo_ratio(params["demo_ratio"])
        assert isinstance(schedule, LinearForgetting) and schedule.start == 1.0
        assert forger_zoo.FORGETTING_EPISODES_RANGE[0] <= schedule.episodes <= forger_zoo.FORGETTING_EPISODES_RANGE[1]
        assert schedule.end in forger_zoo.DEMO_FLOORS
        floors.add(schedule.end)
        assert forger_zoo.LEARNING_RATE_RANGE[0] <= params["learning_rate"] <= forger_zoo.LEARNING_RATE_RANGE[1]
        assert forger_zoo.MARGIN_RANGE[0] <= params["margin"] <= forger_zoo.MARGIN_RANGE[1]
        assert params["batch_size"] in forger_zoo.BATCH_SIZES
        assert params["target_update_interval"] in forger_zoo.TARGET_UPDATE_INTERVALS
        assert params["n_step"] in forger_zoo.N_STEPS and params["pretrain_steps"] in forger_zoo.PRETRAIN_STEPS
        dqfd = forger_zoo.sample_dqfd_params(study.ask(), 0, 1, {})
        assert set(dqfd) == set(params) - {"demo_ratio"}
    assert 0.0 in floors and len(floors) > 1  # "linear(d)" and "linear(d, end=floor)" both occur


def test_optimize_runs_end_to_end(tmp_cwd, data_dir, monkeypatch):
    # keep the trials tiny (no long imitating phase, small batches) and stable (both must complete)
    monkeypatch.setattr(forger_zoo, "PRETRAIN_STEPS", (0, 10))
    monkeypatch.setattr(forger_zoo, "BATCH_SIZES", (8, 16))
    monkeypatch.setattr(forger_zoo, "LEARNING_RATE_RANGE", (1e-4, 1e-3))
    flags = ["-optimize", "--n-trials", "2", "-n", "200", "--sampler", "random", "--pruner", "none", "--no-optim-plots"]
    train_main([*QUICK, "--algo", "forger_dqn", "--seed", "0", *flags, "--n-evaluations", "1", "--eval-episodes", "1"])
    (report,) = (tmp_cwd / "logs" / "forger_dqn").glob("report_CartPole-v1_2-trials-200-random-none_*.csv")
    with open(report) as file:
        trials = list(csv.DictReader(file))
    assert [trial["state"] for trial in trials] == ["COMPLETE", "COMPLETE"]
    assert {"params_forgetting_episodes", "params_demo_floor", "params_margin", "params_n_step"} <= set(trials[0])


def test_default_conf_is_the_packages_and_its_absence_names_conf(tmp_cwd, monkeypatch):
    register_zoo()
    # the files ship inside the package; the repository's zoo_hyperparams/ links to them
    shipped = Path(forger_zoo.__file__).resolve().parent / "hyperparams"
    assert HYPERPARAMS.resolve() == shipped
    for algo in ("forger_dqn", "forger_qrdqn", "dqfd"):
        assert default_conf_file(algo) == str(shipped / f"{algo}.yml")
        manager = ForgERExperimentManager(argparse.Namespace(conf_file=None), algo, "CartPole-v1", "logs")
        assert manager.config == str(shipped / f"{algo}.yml") == manager.args.conf_file
    # the zoo's other algorithms keep the zoo's default
    assert ForgERExperimentManager(argparse.Namespace(), "dqn", "CartPole-v1", "logs").config.endswith("hyperparams/dqn.yml")

    # an algorithm without a file of its own
    monkeypatch.setattr(forger_zoo, "HYPERPARAMS_DIR", tmp_cwd / "missing")
    with pytest.raises(FileNotFoundError, match="-conf/--conf-file"):
        default_conf_file("forger_dqn")
    with pytest.raises(FileNotFoundError, match="-conf"):
        train_main([*QUICK, "--algo", "dqfd"])
    # an explicit file needs no default
    manager = ForgERExperimentManager(
        argparse.Namespace(), "dqfd", "CartPole-v1", "logs", config=str(HYPERPARAMS / "dqfd.yml")
    )
    assert manager.config == str(HYPERPARAMS / "dqfd.yml")


def test_forger_qrdqn_trains_from_its_file_through_the_zoo(tmp_cwd, monkeypatch):
    monkeypatch.setenv(DATA_DIR_VARIABLE, str(tmp_cwd / "data"))
    train_main([*QUICK, "--algo", "forger_qrdqn", "--seed", "0", "-n", "100", "-params", "pretrain_steps:10", "batch_size:16"])
    model = ForgERQRDQN.load(tmp_cwd / "logs" / "forger_qrdqn" / "CartPole-v1_1" / "CartPole-v1.zip")
    assert (model.pretrain_steps_done, model.forging_timesteps, model.n_quantiles) == (10, 100, 10)
    assert model.demonstrations == dataset_path("cartpole-high") and model.demo_ratio == LinearForgetting(30)
