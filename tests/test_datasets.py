import json
import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sb3_forger import ForgERDQN, datasets
from sb3_forger.datasets import DATASETS, dataset_path, ensure_dataset, is_dataset_name
from sb3_forger.datasets.presets import ENV_PRESETS, QUALITIES
from sb3_forger.demonstrations import load_demonstrations
from sb3_forger.envs.discretize import CAR_RACING_ACTIONS, LUNAR_LANDER_ACTIONS, get_discretizer
from sb3_forger.registration import GYM_IDS


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_FORGER_DATA", str(tmp_path / "data"))
    return tmp_path / "data"


def test_every_preset_has_every_tier():
    expected = {f"{name.lower()}-{quality}" for name in ENV_PRESETS for quality in QUALITIES}
    assert set(DATASETS) == expected
    assert DATASETS["lunarlandercontinuous-high"].discretize == "lunar-lander-4"
    assert DATASETS["carracing-low"].discretize == "car-racing-4"
    assert DATASETS["cartpole-high"].discretize is None
    assert is_dataset_name("acrobot-low") and not is_dataset_name("acrobot") and not is_dataset_name(3)


def test_dataset_path_follows_the_environment_variable(data_dir):
    assert dataset_path("cartpole-low") == os.path.join(str(data_dir), "cartpole-low.npz")
    assert dataset_path("cartpole-low", "/elsewhere") == "/elsewhere/cartpole-low.npz"


def test_unknown_name_is_rejected_with_the_known_names():
    with pytest.raises(ValueError, match="Unknown dataset 'cartpole-best'.*cartpole-high"):
        ensure_dataset("cartpole-best")


def test_ensure_dataset_records_once_in_the_tier_band(data_dir):
    path = ensure_dataset("cartpole-low")
    episodes = load_demonstrations(path)
    assert len(episodes) == DATASETS["cartpole-low"].n_episodes
    low, high = ENV_PRESETS["CartPole"].bands["low"]
    returns = np.array([episode.rews.sum() for episode in episodes])
    assert np.all((returns >= low) & (returns <= high))
    with open(path[: -len(".npz")] + ".json") as file:
        assert json.load(file)["return_mean"] == pytest.approx(returns.mean())
    modified = os.stat(path).st_mtime_ns
    assert ensure_dataset("cartpole-low") == path
    assert os.stat(path).st_mtime_ns == modified  # not recorded twice


def test_a_dataset_name_is_resolved_by_datasets_load_not_by_the_algorithm(data_dir, tmp_path):
    # the algorithm never records a dataset: a name that is not a path is refused, naming the function that resolves it
    with pytest.raises(FileNotFoundError, match=r"sb3_forger\.datasets\.load\('cartpole-low'\)"):
        ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations="cartpole-low", learning_starts=0)
    episodes = datasets.load("cartpole-low")
    recorded = load_demonstrations(dataset_path("cartpole-low"))
    assert len(episodes) == len(recorded) == DATASETS["cartpole-low"].n_episodes
    for loaded, on_disk in zip(episodes, recorded):
        np.testing.assert_array_equal(loaded.acts, on_disk.acts)
    model = ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations=episodes, learning_starts=0)
    assert model.replay_buffer.demo.num_transitions() == sum(len(episode) for episode in recorded)


def test_discretized_envs_pass_the_checker_and_send_the_table_actions():
    discretized = {env_id for env_id, (entry_point, _, _) in GYM_IDS.items() if entry_point.endswith(":make_discretized")}
    assert discretized == {"sb3_forger/LunarLanderContinuousDiscretized-v0", "sb3_forger/CarRacingDiscretized-v0"}
    env = gym.make("sb3_forger/LunarLanderContinuousDiscretized-v0")
    assert env.action_space == gym.spaces.Discrete(4)
    check_env(env, skip_render_check=True)
    sent = []
    inner = env.unwrapped
    original_step = inner.step
    inner.step = lambda action: (sent.append(np.array(action)), original_step(action))[1]
    env.reset(seed=0)
    for action in range(4):
        env.step(action)
    # (reset itself steps once with a no-op)
    np.testing.assert_array_equal(np.stack(sent[-4:]), LUNAR_LANDER_ACTIONS)


def test_car_racing_4_is_gymnasiums_set_without_the_no_op():
    discretizer = get_discretizer("car-racing-4", gym.spaces.Box(np.array([-1, 0, 0]), np.array([1, 1, 1]), dtype=np.float32))
    np.testing.assert_array_equal(discretizer.actions, CAR_RACING_ACTIONS[1:])
    # full throttle straight ahead is nearest to "gas", a hard right to "steer right"
    assert discretizer(np.array([0.0, 1.0, 0.0])) == 2
    assert discretizer(np.array([1.0, 0.0, 0.0])) == 1
