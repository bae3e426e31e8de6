"""Minari datasets in and out (``sb3_forger.datasets.minari``): newest stack only, Minari needs numpy >= 2."""

import contextlib
import io
import os
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

minari = pytest.importorskip("minari")

from minari.data_collector import EpisodeBuffer  # noqa: E402
from test_hierarchical_forger import CHAIN, ITEMS, SMALL, expert, make_env  # noqa: E402

from sb3_forger import ForgERDQN  # noqa: E402
from sb3_forger.datasets.cli import main  # noqa: E402
from sb3_forger.datasets.minari import collect_minari_dataset, save_minari_dataset  # noqa: E402
from sb3_forger.demonstrations import TRUNCATION_KEY, Episode, load_demonstrations, validate_demonstrations  # noqa: E402
from sb3_forger.demonstrations.minari import INFOS_PER_ACTION, check_dataset_spaces, load_minari_demonstrations  # noqa: E402
from sb3_forger.experts.rollouts import collect_episodes  # noqa: E402
from sb3_forger.hierarchy import extract_chain  # noqa: E402
from sb3_forger.hierarchy.hierarchical_forger import HierarchicalForgER  # noqa: E402

pytestmark = [
    pytest.mark.minari,
    # Minari's advice when a dataset is written without an environment (the hand-built ones here)
    pytest.mark.filterwarnings("ignore:`eval_env` is set to None", "ignore:env_spec is None"),
]

CARTPOLE_OBS = gym.make("CartPole-v1").observation_space
DOCS = os.path.join(os.path.dirname(__file__), "..", "docs", "demonstrations.md")


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    """Every test gets its own empty Minari root."""
    root = tmp_path / "minari_root"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _hand_built(dataset_id, buffers, observation_space=CARTPOLE_OBS, action_space=None):
    """A dataset written with Minari's own API, as a third party would, not with sb3_forger's writer."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            observation_space=observation_space,
            action_space=spaces.Discrete(2) if action_space is None else action_space,
            jpeg_encoding=False,
        )


def _buffer(n_acts, terminated, truncated, obs=None, actions=None, infos=None):
    last = np.arange(n_acts) == n_acts - 1
    return EpisodeBuffer(
        observations=np.arange((n_acts + 1) * 4, dtype=np.float32).reshape(n_acts + 1, 4) / 100 if obs is None else obs,
        actions=np.arange(n_acts) % 2 if actions is None else actions,
        rewards=np.arange(1, n_acts + 1, dtype=np.float64),
        terminations=last & terminated,
        truncations=last & truncated,
        infos=infos,
    )


def _one_line_error(capsys, command):
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith(f"sb3-forger {command}: error: ")
    return lines[0][len(f"sb3-forger {command}: error: ") :]


# ------------------------------------------------------------------------------------------------ Minari in


def test_episode_data_maps_onto_episodes():
    # DataCollector's layout: infos have the reset info first (T+1 rows)
    infos = {"step": np.arange(4), "inventory": {"wood": np.array([0, 0, 1, 2])}}
    _hand_built("test/third-party-v0", [_buffer(3, True, False, infos=infos), _buffer(2, False, True)])
    episodes = load_demonstrations("minari:test/third-party-v0")
    assert [len(episode) for episode in episodes] == [3, 2]
    first, second = episodes
    np.testing.assert_array_equal(first.obs, np.arange(16, dtype=np.float32).reshape(4, 4) / 100)
    np.testing.assert_array_equal(first.acts, [0, 1, 0])
    assert first.rews.dtype == np.float32
    np.testing.assert_array_equal(first.rews, [1.0, 2.0, 3.0])
    assert first.terminated is True
    # a truncated episode bootstraps its last state
    assert second.terminated is False
    # one info per action: the reset row (step 0, wood 0) is dropped
    assert [int(info["step"]) for info in first.infos] == [1, 2, 3]
    assert [int(info["inventory"]["wood"]) for info in first.infos] == [0, 1, 2]
    assert first.infos[-1][TRUNCATION_KEY] is False
    assert second.infos is None
    validate_demonstrations(episodes, CARTPOLE_OBS, spaces.Discrete(2))


def test_a_minari_dataset_object_and_a_filtered_one():
    dataset = _hand_built("test/objects-v0", [_buffer(3, True, False), _buffer(5, False, True), _buffer(4, True, False)])
    assert [len(episode) for episode in load_demonstrations(dataset)] == [3, 5, 4]
    longer = dataset.filter_episodes(lambda episode: len(episode) > 3)
    assert [len(episode) for episode in load_demonstrations(longer)] == [5, 4]


def test_dict_observations_stay_dicts():
    space = spaces.Dict({"image": spaces.Box(0, 255, (2, 2, 1), np.uint8), "inventory": spaces.Box(0, 9, (3,), np.int64)})
    obs = {"image": np.arange(5 * 4, dtype=np.uint8).reshape(5, 2, 2, 1), "inventory": np.arange(15).reshape(5, 3) % 9}
    _hand_built("test/dict-v0", [_buffer(4, True, False, obs=obs)], observation_space=space)
    (episode,) = load_demonstrations("minari:test/dict-v0")
    assert sorted(episode.obs) == ["image", "inventory"]
    np.testing.assert_array_equal(episode.obs["image"], obs["image"])
    np.testing.assert_array_equal(episode.obs["inventory"], obs["inventory"])
    validate_demonstrations([episode], space, spaces.Discrete(2))


def test_misaligned_data_gets_the_same_error_as_episodes():
    # four observations for four actions: the final observation is missing
    obs = np.zeros((4, 4), np.float32)
    _hand_built("test/misaligned-v0", [_buffer(4, True, False, obs=obs)])
    expected = "demonstrations[0].obs has 4 entries for 4 actions (expected 5): obs must have T+1 entries for T actions"
    with pytest.raises(ValueError, match=re.escape(expected)):
        load_demonstrations([Episode(obs=obs, acts=np.zeros(4, np.int64), rews=np.ones(4), terminated=True)])
    with pytest.raises(ValueError, match=re.escape(expected)):
        load_demonstrations("minari:test/misaligned-v0")
    with pytest.raises(ValueError, match=re.escape(expected)):
        ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations="minari:test/misaligned-v0")


def test_out_of_range_actions_are_refused_as_for_any_source():
    _hand_built("test/bad-actions-v0", [_buffer(3, True, False, actions=np.array([0, 1, 2]))])
    with pytest.raises(ValueError, match=re.escape("demonstrations[0].acts has action 2 at step 2, outside [0, 2)")):
        ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations="minari:test/bad-actions-v0")


def test_a_termination_before_the_end_is_refused():
    buffer = _buffer(4, False, False)
    buffer = EpisodeBuffer(
        observations=buffer.observations,
        actions=buffer.actions,
        rewards=buffer.rewards,
        terminations=np.array([False, True, False, True]),
        truncations=np.zeros(4, bool),
    )
    _hand_built("test/joined-v0", [buffer])
    with pytest.raises(ValueError, match=re.escape("demonstrations[0]: terminations[1] is True before the last step (3)")):
        load_demonstrations("minari:test/joined-v0")


def test_infos_of_the_wrong_length_are_refused():
    _hand_built("test/bad-infos-v0", [_buffer(3, True, False, infos={"x": np.arange(7)})])
    with pytest.raises(ValueError, match=re.escape("demonstrations[0].infos['x'] has 7 entries for 3 actions: expected 3")):
        load_demonstrations("minari:test/bad-infos-v0")


def test_recorded_spaces_must_match_the_model(minari_root):
    dataset = _hand_built("test/cartpole-v0", [_buffer(3, True, False)])
    with pytest.raises(ValueError, match=re.escape("(its shape (4,) differs from (2,))")) as info:
        ForgERDQN("MlpPolicy", "MountainCar-v0", demonstrations=dataset)
    assert "was recorded with the observation space" in str(info.value)
    # CartPole data recorded with 3 actions: every recorded action fits Discrete(2), the recorded space does not
    _hand_built("test/three-actions-v0", [_buffer(3, True, False)], action_space=spaces.Discrete(3))
    with pytest.raises(ValueError, match=re.escape("the action space Discrete(3) but the environment's is Discrete(2)")):
        ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations="minari:test/three-actions-v0")
    # a channel-last image dataset fits a channel-first model space
    image = spaces.Box(0, 255, (8, 6, 3), np.uint8)
    _hand_built("test/images-v0", [_buffer(1, True, False, obs=np.zeros((2, 8, 6, 3), np.uint8))], observation_space=image)
    check_dataset_spaces("minari:test/images-v0", spaces.Box(0, 255, (3, 8, 6), np.uint8), spaces.Discrete(2))


def test_a_missing_id_is_never_downloaded(monkeypatch):
    import minari.storage.hosting

    def no_download(*args, **kwargs):
        raise AssertionError("a download was attempted")

    monkeypatch.setattr(minari.storage.hosting, "download_dataset", no_download)
    monkeypatch.setattr(minari, "download_dataset", no_download)
    _hand_built("test/present-v0", [_buffer(2, True, False)])
    with pytest.raises(FileNotFoundError) as info:
        load_demonstrations("minari:D4RL/door/human-v2")
    message = str(info.value)
    assert "No local Minari dataset 'D4RL/door/human-v2'" in message
    assert "minari.list_local_datasets()): test/present-v0" in message
    assert "`minari download D4RL/door/human-v2`" in message


def test_without_minari_the_error_says_how_to_install_it(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "minari", None)  # what the default stack (numpy < 2) has: no minari
    with pytest.raises(ImportError, match=re.escape('pip install "sb3-forger[minari]"')) as info:
        load_demonstrations("minari:test/anything-v0")
    assert "needs numpy >= 2 and Python >= 3.11" in str(info.value)


def test_a_malformed_id_is_named():
    with pytest.raises(ValueError, match=re.escape("'minari:no-version': the dataset id 'no-version' is not a Minari")):
        load_demonstrations("minari:no-version")


# ------------------------------------------------------------------------------------------------ Minari out


def test_writer_flags_infos_and_dict_observations():
    space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,), np.float32), "cell": spaces.Discrete(5)})
    episodes = [
        Episode(
            obs={"pos": np.zeros((3, 2), np.float32), "cell": np.array([0, 1, 4])},
            acts=np.array([1, 0]),
            rews=np.array([0.5, 1.5], np.float32),
            terminated=True,
            infos=[
                {"inventory": {"wood": 1}, "name": "a", "blob": object()},
                {"inventory": {"wood": 2}, "name": "b", "blob": object(), TRUNCATION_KEY: False, "late": 1},
            ],
        ),
        Episode(
            obs={"pos": np.ones((2, 2), np.float32), "cell": np.array([2, 3])},
            acts=np.array([1]),
            rews=np.array([-1.0], np.float32),
            terminated=False,
            infos=[{"inventory": {"wood": 0}, "name": "c", "blob": None, TRUNCATION_KEY: True}],
        ),
    ]
    with pytest.raises(ValueError, match="give ref_min_score and ref_max_score together"):
        save_minari_dataset(episodes, "test/written-v0", space, spaces.Discrete(2), ref_min_score=0.0)
    dataset = save_minari_dataset(
        episodes,
        "test/written-v0",
        space,
        spaces.Discrete(2),
        metadata={"note": "hand made"},
        ref_min_score=-2.0,
        ref_max_score=6.0,
    )
    # (2 - -2) / (6 - -2)
    np.testing.assert_allclose(minari.get_normalized_score(dataset, np.array([2.0])), [0.5])
    stored = list(dataset.iterate_episodes())
    np.testing.assert_array_equal(stored[0].terminations, [False, True])
    np.testing.assert_array_equal(stored[0].truncations, [False, False])
    np.testing.assert_array_equal(stored[1].terminations, [False])
    np.testing.assert_array_equal(stored[1].truncations, [True])
    block = dataset.storage.metadata["sb3_forger"]
    assert block["note"] == "hand made" and block["infos_rows"] == INFOS_PER_ACTION
    assert block["infos_dropped"] == ["blob", "late"]
    first, second = load_demonstrations("minari:test/written-v0")
    np.testing.assert_array_equal(first.obs["cell"], [0, 1, 4])
    np.testing.assert_array_equal(second.obs["pos"], np.ones((2, 2)))
    assert (first.terminated, second.terminated) == (True, False)
    assert [(int(info["inventory"]["wood"]), info["name"]) for info in first.infos] == [(1, "a"), (2, "b")]
    assert (first.infos[-1][TRUNCATION_KEY], second.infos[-1][TRUNCATION_KEY]) == (False, True)


def test_writer_refuses_an_existing_id_and_replaces_it_with_overwrite(minari_root):
    episode = Episode(obs=np.zeros((3, 4), np.float32), acts=np.array([0, 1]), rews=np.ones(2), terminated=True)
    save_minari_dataset([episode], "test/again-v0", CARTPOLE_OBS, spaces.Discrete(2))
    with pytest.raises(FileExistsError, match="already exists"):
        save_minari_dataset([episode, episode], "test/again-v0", CARTPOLE_OBS, spaces.Discrete(2))
    assert minari.load_dataset("test/again-v0").total_episodes == 1
    save_minari_dataset([episode, episode], "test/again-v0", CARTPOLE_OBS, spaces.Discrete(2), overwrite=True)
    assert minari.load_dataset("test/again-v0").total_episodes == 2
    # nothing left over from the replacement (a hidden backup is removed once the new dataset is written)
    assert sorted(os.listdir(minari_root / "test")) == ["again-v0", "namespace_metadata.json"]


def test_writer_builds_the_dataset_aside_and_keeps_the_old_one_when_it_fails(minari_root, monkeypatch):
    episode = Episode(obs=np.zeros((3, 4), np.float32), acts=np.array([0, 1]), rews=np.ones(2), terminated=True)
    save_minari_dataset([episode], "test/kept-v0", CARTPOLE_OBS, spaces.Discrete(2))
    create = minari.create_dataset_from_buffers
    seen = []

    def fails_once_written(*args, **kwargs):
        written = create(*args, **kwargs)
        old = minari.MinariDataset(str(minari_root / "test" / "kept-v0" / "data"))
        seen.append((written.total_episodes, old.total_episodes, os.environ["MINARI_DATASETS_PATH"]))
        raise OSError("No space left on device")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", fails_once_written)
    with pytest.raises(OSError, match="No space left on device"):
        save_minari_dataset([episode, episode], "test/kept-v0", CARTPOLE_OBS, spaces.Discrete(2), overwrite=True)
    # the new dataset was complete while the old one stayed in place, under a root of its own in a hidden folder
    ((new_episodes, old_episodes, root),) = seen
    assert (new_episodes, old_episodes) == (2, 1)
    assert re.fullmatch(re.escape(str(minari_root / "test")) + r"/\.kept-v0\.[0-9a-f]{16}\.partial/root", root)
    assert os.environ["MINARI_DATASETS_PATH"] == str(minari_root)
    assert minari.load_dataset("test/kept-v0").total_episodes == 1
    assert sorted(os.listdir(minari_root / "test")) == ["kept-v0", "namespace_metadata.json"]

    monkeypatch.setattr(minari, "create_dataset_from_buffers", create)
    save_minari_dataset([episode], "plain-v0", CARTPOLE_OBS, spaces.Discrete(2))  # no namespace
    assert minari.load_dataset("plain-v0").total_episodes == 1
    assert sorted(os.listdir(minari_root)) == ["plain-v0", "test"] and os.listdir(minari_root / "plain-v0") == ["data"]


def test_round_trip_collect_load_train_save_reload(tmp_path, capsys):
    # the noise-free CartPole expert always balances for the 500-step limit: a band of [500, 500] gets truncated episodes
    argv = ["collect-demos", "--env", "CartPole-v1", "--return-range", "500", "500", "--episodes", "2"]
    argv += ["--format", "minari", "--dataset-id", "sb3_forger/cartpole-top-v0", "--ref-episodes", "2", "--no-progress"]
    assert main(argv) == 0
    assert "to the Minari dataset sb3_forger/cartpole-top-v0" in capsys.readouterr().out

    dataset = minari.load_dataset("sb3_forger/cartpole-top-v0")
    assert (dataset.total_episodes, dataset.total_steps) == (2, 1000)
    assert dataset.env_spec.id == "CartPole-v1"
    data = dataset[0]
    assert not data.terminations.any() and data.truncations[-1]
    metadata = dataset.storage.metadata
    block = metadata["sb3_forger"]
    assert block["return_band"] == [500.0, 500.0] and block["tier"] == "custom"
    assert block["expert"].startswith("CartPoleExpert") and block["noise"]["mode"] == "epsilon"
    assert block["env_id"] == "CartPole-v1" and block["storage"] == "minari"
    assert block["episode_returns"] == [500.0, 500.0]
    # the noise-free expert's reference is the time limit; uniformly random actions last a few dozen steps
    assert metadata["ref_max_score"] == 500.0
    assert 8.0 <= metadata["ref_min_score"] <= 100.0
    normalized = minari.get_normalized_score(dataset, np.array([metadata["ref_min_score"], 500.0]))
    np.testing.assert_allclose(normalized, [0.0, 1.0])

    model = ForgERDQN(
        "MlpPolicy", "CartPole-v1", demonstrations=dataset, pretrain_steps=5, learning_starts=10, batch_size=8, seed=0
    )
    assert model.demonstrations == "minari:sb3_forger/cartpole-top-v0"
    assert model.replay_buffer.num_demo_transitions == 1000
    model.learn(total_timesteps=20)
    model.save(tmp_path / "model.zip")
    loaded = ForgERDQN.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"))
    assert loaded.demonstrations == "minari:sb3_forger/cartpole-top-v0"
    loaded.learn(total_timesteps=10)
    assert loaded.replay_buffer.num_demo_transitions == 1000

    # inspect-demos reads the same dataset
    assert main(["inspect-demos", "minari:sb3_forger/cartpole-top-v0"]) == 0
    out = capsys.readouterr().out
    assert "tier: custom" in out and "ref_max_score: 500.0" in out
    assert "return histogram (2 episodes, mean 500.0, min 500.0, max 500.0)" in out


def test_a_filtered_dataset_is_kept_as_episodes():
    dataset = _hand_built("test/filtered-v0", [_buffer(3, True, False), _buffer(40, False, True)])
    model = ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations=dataset.filter_episodes(lambda episode: len(episode) > 3))
    assert isinstance(model.demonstrations, list) and [len(episode) for episode in model.demonstrations] == [40]
    model = ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations=dataset)
    assert model.demonstrations == "minari:test/filtered-v0"


def test_discretized_tier_records_the_discrete_action_set():
    pytest.importorskip("Box2D")
    _, block = collect_minari_dataset(
        "LunarLanderContinuous-v2",
        "sb3_forger/llc-v0",
        1,
        return_range=(-1000, 1000),
        discretize="lunar-lander-4",
        ref_episodes=0,
    )
    dataset = minari.load_dataset("sb3_forger/llc-v0")
    assert dataset.action_space == spaces.Discrete(4)
    assert dataset.env_spec.kwargs["continuous"] is True
    assert block["discretizer"]["name"] == "lunar-lander-4"
    assert "ref_min_score" not in dataset.storage.metadata
    (episode,) = load_minari_demonstrations(dataset)
    validate_demonstrations([episode], dataset.observation_space, spaces.Discrete(4))


# ------------------------------------------------------------------------------------------------ HierarchicalForgER


class InventoryInfos(gym.Wrapper):
    """The corridor with its inventory also in each step's info, as Crafter and MineRL report it (item -> count)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        inventory = {item: int(count) for item, count in zip(ITEMS, obs["inventory"])}
        return obs, reward, terminated, truncated, {**info, "inventory": inventory}


def _corridor_episodes():
    """Four 12-step episodes of the scripted expert: chop 2 wood, walk back, craft 1 plank (CHAIN)."""
    env = InventoryInfos(make_env(12, random_start=True))
    return env, collect_episodes(env, expert, 4, seed=0)


def _hierarchy(demonstrations, **model_kwargs):
    return HierarchicalForgER(
        make_env(),
        "extract",
        demonstrations=demonstrations,
        model_kwargs={**SMALL, **model_kwargs},
        inventory_keys=ITEMS,
        ignore=(),
        seed=0,
    )


def _inventories(episode):
    return [{item: int(count) for item, count in info["inventory"].items()} for info in episode.infos]


def _assert_same_slices(hier, reference):
    """Each subgoal's demonstration segments are those of the in-memory episodes, step for step."""
    assert all(reference.subgoal_demonstrations)  # every subgoal has segments to compare
    assert [len(segments) for segments in hier.subgoal_demonstrations] == [
        len(segments) for segments in reference.subgoal_demonstrations
    ]
    for segments, expected in zip(hier.subgoal_demonstrations, reference.subgoal_demonstrations):
        for segment, want in zip(segments, expected):
            assert sorted(segment.obs) == sorted(want.obs)
            for key in want.obs:
                np.testing.assert_array_equal(segment.obs[key], want.obs[key])
            np.testing.assert_array_equal(segment.acts, want.acts)
            np.testing.assert_array_equal(segment.rews, want.rews)
            assert segment.terminated == want.terminated


def test_hierarchy_extracts_the_same_chain_from_a_written_dataset():
    env, episodes = _corridor_episodes()
    save_minari_dataset(episodes, "test/corridor-v0", env.observation_space, env.action_space)
    loaded = load_demonstrations("minari:test/corridor-v0")
    # the nested inventory infos come back one dict per action, counts intact
    assert [_inventories(episode) for episode in loaded] == [_inventories(episode) for episode in episodes]
    # the first episode starts at cell 3 (seed 0): right, chop, chop, left x3 to the table, craft (a wood becomes a
    # plank), then no-ops to the 12-step limit
    assert int(np.argmax(loaded[0].obs["pos"][0])) == 3
    wood, plank = [0, 1, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1], [0] * 6 + [1] * 6
    assert _inventories(loaded[0]) == [{"wood": w, "plank": p} for w, p in zip(wood, plank)]
    # the infos alone give the chain that the observations give
    assert extract_chain(loaded, obs_key=None) == CHAIN
    in_memory = _hierarchy(episodes)
    hier = _hierarchy("minari:test/corridor-v0", pretrain_steps=5, learning_starts=5)
    assert in_memory.chain == CHAIN and hier.chain == CHAIN
    _assert_same_slices(hier, in_memory)
    hier.learn(total_timesteps=30)
    assert hier.num_timesteps == 30


def test_hierarchy_takes_a_third_party_dataset_object():
    env, episodes = _corridor_episodes()
    # Minari's DataCollector layout: the reset info (an empty inventory) first, T+1 rows per key
    buffers = []
    for episode in episodes:
        after = [[info["inventory"][item] for item in ITEMS] for info in episode.infos]
        counts = np.array([[0] * len(ITEMS), *after])
        last = np.arange(len(episode)) == len(episode) - 1
        buffers.append(
            EpisodeBuffer(
                observations=episode.obs,
                actions=episode.acts,
                rewards=episode.rews,
                terminations=last & episode.terminated,
                truncations=last & (not episode.terminated),
                infos={"inventory": {item: counts[:, j] for j, item in enumerate(ITEMS)}},
            )
        )
    dataset = _hand_built("test/corridor-objects-v0", buffers, env.observation_space, env.action_space)
    loaded = load_minari_demonstrations(dataset)
    # the reset row is dropped: infos[t] is the inventory after step t
    assert [_inventories(episode) for episode in loaded] == [_inventories(episode) for episode in episodes]
    hier = _hierarchy(dataset, pretrain_steps=5, learning_starts=5)
    assert hier.chain == CHAIN
    _assert_same_slices(hier, _hierarchy(episodes))
    hier.learn(total_timesteps=20)
    assert hier.num_timesteps == 20


def test_a_saved_hierarchy_finds_its_minari_dataset_again(tmp_path):
    env, episodes = _corridor_episodes()
    save_minari_dataset(episodes, "test/corridor-saved-v0", env.observation_space, env.action_space)
    hier = _hierarchy("minari:test/corridor-saved-v0")
    # kept as the id, as ForgERDQN keeps it, so that a saved hierarchy reads the dataset again from the Minari root
    assert hier.demonstrations == "minari:test/corridor-saved-v0"
    hier.save(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", env=make_env())
    assert loaded.demonstrations == "minari:test/corridor-saved-v0"
    _assert_same_slices(loaded, hier)


# ------------------------------------------------------------------------------------------------ command line


def test_cli_usage_errors(capsys):
    with pytest.raises(SystemExit) as info:
        main(["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--format", "minari"])
    assert info.value.code == 2 and "--format minari needs --dataset-id" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(
            [
                "collect-demos",
                "--env",
                "CartPole-v1",
                "--episodes",
                "1",
                "--format",
                "minari",
                "--dataset-id",
                "a/b-v0",
                "--out",
                "x",
            ]
        )
    assert "drop --out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--dataset-id", "a/b-v0", "--out", "x"])
    assert "--dataset-id is only for --format minari" in capsys.readouterr().err
    assert main(["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--format", "minari", "--dataset-id", "a/b"]) == 2
    assert "'a/b' is not a Minari dataset id" in _one_line_error(capsys, "collect-demos")
    assert main(["inspect-demos", "minari:a/missing-v0"]) == 2
    assert "minari:a/missing-v0: the dataset id 'a/missing-v0' is not" in _one_line_error(capsys, "inspect-demos")
    assert main(["inspect-demos", "minari:ab/missing-v0"]) == 2
    assert "No local Minari dataset 'ab/missing-v0'" in _one_line_error(capsys, "inspect-demos")


def test_cli_refuses_an_existing_id_before_recording(capsys, monkeypatch):
    _hand_built("sb3_forger/taken-v0", [_buffer(2, True, False)])

    def no_recording(*args, **kwargs):
        raise AssertionError("recorded although the dataset exists")

    monkeypatch.setattr("sb3_forger.datasets.tiers.collect_demonstrations", no_recording)
    argv = ["collect-demos", "--env", "CartPole-v1", "--quality", "low", "--episodes", "1", "--format", "minari"]
    assert main([*argv, "--dataset-id", "sb3_forger/taken-v0"]) == 1
    assert "'sb3_forger/taken-v0' already exists" in _one_line_error(capsys, "collect-demos")


# ------------------------------------------------------------------------------------------------ docs


def _docs_example() -> str:
    with open(DOCS) as file:
        text = file.read()
    section = text.split("## From a Minari dataset", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_docs_example_runs_as_written():
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        exec(compile(_docs_example(), DOCS, "exec"), {"__name__": "docs_example"})
    assert output.getvalue().splitlines() == ["[200.0, 400.0]", "[1.]", "minari:sb3_forger/cartpole-medium-v0"]
