import dataclasses
import json
import os
import subprocess
import sys
from types import SimpleNamespace
from typing import Any, Dict, List, Optional

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_forger.common.json_utils import library_versions, to_jsonable
from sb3_forger.demonstrations import (
    NPZ_FORMAT,
    DemonstrationFileError,
    Episode,
    PickleRequiredError,
    demonstrations_summary,
    load_demonstrations,
    save_demonstrations_npz,
    validate_demonstrations,
)
from sb3_forger.experts.rollouts import collect_episodes

N_ACTIONS = 3
OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
ACT_SPACE = spaces.Discrete(N_ACTIONS)


def action_for(step_code: np.ndarray) -> np.ndarray:
    """The action the hand-made demonstrator takes in the observation that encodes ``step_code``."""
    return (np.asarray(step_code, dtype=np.int64) * 7 + 1) % N_ACTIONS


def make_episode(
    length: int,
    offset: int = 0,
    terminated: bool = True,
    infos: Optional[List[Dict[str, Any]]] = None,
    dtype: Any = np.float32,
) -> Episode:
    """Episode whose obs[t] encodes offset + t, acts[t] = action_for(offset + t) and rews[t] = offset + t."""
    codes = np.arange(offset, offset + length + 1)
    obs = np.stack([codes, -codes], axis=1).astype(dtype)
    return Episode(
        obs=obs,
        acts=action_for(codes[:-1]),
        rews=codes[:-1].astype(np.float32),
        terminated=terminated,
        infos=infos,
    )


def assert_aligned(episode: Episode, length: int, offset: int) -> None:
    """Every action is paired with the observation and reward of its own step."""
    assert len(episode) == length
    obs = np.asarray(episode.obs)
    assert obs.shape == (length + 1, 2)
    np.testing.assert_array_equal(obs[:, 0], np.arange(offset, offset + length + 1))
    np.testing.assert_array_equal(episode.acts, action_for(obs[:-1, 0]))
    np.testing.assert_array_equal(episode.rews, obs[:-1, 0])


LENGTHS = [4, 1, 6, 3]
OFFSETS = [0, 100, 200, 300]


def make_dataset(terminated=(True, False, True, False)) -> List[Episode]:
    return [make_episode(n, off, term) for n, off, term in zip(LENGTHS, OFFSETS, terminated)]


# ------------------------------------------------------------------------------------------------------------------
# Episode, summary, npz round trips
# ------------------------------------------------------------------------------------------------------------------


def test_episode_len_and_return():
    episode = make_episode(5, offset=1)
    assert len(episode) == 5
    assert episode.episode_return == pytest.approx(sum(range(1, 6)))
    assert len(make_episode(0)) == 0


def test_steps_cut_a_piece_that_terminates_only_at_a_terminated_end():
    obs = {"x": np.arange(6.0)[:, None], "inventory": np.arange(6)[:, None] * 10}
    episode = Episode(obs=obs, acts=np.arange(5), rews=np.arange(5.0) / 2, terminated=True, infos=[{"t": t} for t in range(5)])
    middle = episode.steps(1, 3)
    np.testing.assert_array_equal(middle.obs["x"][:, 0], [1.0, 2.0, 3.0])  # the observation after step 2 included
    np.testing.assert_array_equal(middle.obs["inventory"][:, 0], [10, 20, 30])
    np.testing.assert_array_equal(middle.acts, [1, 2])
    np.testing.assert_array_equal(middle.rews, [0.5, 1.0])
    assert middle.infos == [{"t": 1}, {"t": 2}] and not middle.terminated
    tail = episode.steps(3, 5)
    assert tail.terminated and len(tail) == 2
    assert not dataclasses.replace(episode, terminated=False).steps(3, 5).terminated
    flat = Episode(obs=np.arange(4.0)[:, None], acts=np.arange(3), rews=np.zeros(3), terminated=False)
    np.testing.assert_array_equal(flat.steps(0, 3).obs[:, 0], [0.0, 1.0, 2.0, 3.0])
    assert flat.steps(0, 1).infos is None
    for start, stop in [(2, 2), (-1, 2), (0, 4)]:
        with pytest.raises(ValueError, match="need 0 <= start < stop <= 3"):
            flat.steps(start, stop)


def test_summary():
    summary = demonstrations_summary(make_dataset())
    returns = [sum(range(off, off + n)) for n, off in zip(LENGTHS, OFFSETS)]
    assert summary["n_episodes"] == 4
    assert summary["n_transitions"] == sum(LENGTHS)
    assert summary["n_terminated"] == 2
    assert summary["return_mean"] == pytest.approx(np.mean(returns))
    assert summary["return_std"] == pytest.approx(np.std(returns))
    assert summary["return_min"] == pytest.approx(min(returns))
    assert summary["return_max"] == pytest.approx(max(returns))
    assert np.isnan(demonstrations_summary([])["return_mean"])


def test_npz_round_trip_preserves_alignment(tmp_path):
    path = tmp_path / "demos.npz"
    episodes = make_dataset() + [make_episode(0, 400, True)]
    save_demonstrations_npz(episodes, path)
    loaded = load_demonstrations(path)
    assert len(loaded) == len(episodes)
    for episode, n, off in zip(loaded, LENGTHS, OFFSETS):
        assert_aligned(episode, n, off)
        assert episode.rews.dtype == np.float32
        assert episode.obs.dtype == np.float32
    assert [e.terminated for e in loaded] == [True, False, True, False, True]
    assert len(loaded[-1]) == 0 and loaded[-1].obs[0, 0] == 400
    validate_demonstrations(loaded, OBS_SPACE, ACT_SPACE)

    # The documented on-disk layout.
    with np.load(path, allow_pickle=False) as data:
        assert str(data["format"]) == NPZ_FORMAT
        np.testing.assert_array_equal(data["lengths"], LENGTHS + [0])
        np.testing.assert_array_equal(data["terminated"], [True, False, True, False, True])
        assert data["obs"].shape == (sum(LENGTHS) + 5, 2)
        assert data["acts"].shape == (sum(LENGTHS),)
        assert data["rews"].shape == (sum(LENGTHS),)
        assert "infos" not in data.files


def test_npz_round_trip_dict_obs(tmp_path):
    observation_space = spaces.Dict(
        {
            "pos": spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32),
            "img": spaces.Box(0, 255, shape=(3, 3), dtype=np.uint8),
        }
    )
    episodes = []
    for n, off in zip(LENGTHS, OFFSETS):
        base = make_episode(n, off)
        img = np.broadcast_to((np.arange(off, off + n + 1) % 256)[:, None, None], (n + 1, 3, 3)).astype(np.uint8)
        episodes.append(Episode(obs={"pos": base.obs, "img": img}, acts=base.acts, rews=base.rews, terminated=True))
    path = tmp_path / "dict_demos.npz"
    save_demonstrations_npz(episodes, path)
    with np.load(path) as data:
        assert {"obs/pos", "obs/img"} <= set(data.files) and "obs" not in data.files
    loaded = load_demonstrations(str(path))
    validate_demonstrations(loaded, observation_space, ACT_SPACE)
    for episode, n, off in zip(loaded, LENGTHS, OFFSETS):
        assert set(episode.obs) == {"pos", "img"}
        assert episode.obs["img"].dtype == np.uint8
        np.testing.assert_array_equal(episode.obs["img"][:, 1, 2], np.arange(off, off + n + 1) % 256)
        assert_aligned(Episode(episode.obs["pos"], episode.acts, episode.rews, True), n, off)


def test_npz_infos_round_trip(tmp_path):
    infos = [{"inventory": {"log": np.int64(t)}, "pos": np.arange(2) + t} for t in range(3)]
    infos[-1]["TimeLimit.truncated"] = True
    episodes = [make_episode(3, 0, terminated=False, infos=infos)]
    path = tmp_path / "with_infos.npz"
    save_demonstrations_npz(episodes, path, include_infos=True)
    loaded = load_demonstrations(path)
    assert [info["inventory"]["log"] for info in loaded[0].infos] == [0, 1, 2]
    assert loaded[0].infos[2]["pos"] == [2, 3]
    assert loaded[0].infos[2]["TimeLimit.truncated"] is True
    with pytest.raises(ValueError, match=r"demonstrations\[0\]\.infos"):
        save_demonstrations_npz([make_episode(2)], tmp_path / "no_infos.npz", include_infos=True)
    assert not (tmp_path / "no_infos.npz").exists()


def _listing(folder) -> List[str]:
    return sorted(os.listdir(folder))


def test_failed_save_writes_nothing(tmp_path):
    path = tmp_path / "demos.npz"
    save_demonstrations_npz(make_dataset(), path)
    before = path.read_bytes()

    bad = make_dataset()
    bad[2] = Episode(obs=bad[2].obs[:-1], acts=bad[2].acts, rews=bad[2].rews, terminated=True)
    with pytest.raises(ValueError, match=r"demonstrations\[2\]\.obs"):
        save_demonstrations_npz(bad, path)
    with pytest.raises(ValueError, match="empty"):
        save_demonstrations_npz([], tmp_path / "empty.npz")
    assert path.read_bytes() == before
    assert _listing(tmp_path) == ["demos.npz"]


def test_interrupted_save_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "demos.npz"
    save_demonstrations_npz(make_dataset(), path)
    before = path.read_bytes()

    def interrupted_savez(file, **arrays):
        file.write(b"PK\x03\x04 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", interrupted_savez)
    with pytest.raises(KeyboardInterrupt):
        save_demonstrations_npz([make_episode(2, 7)], path)
    assert path.read_bytes() == before
    assert _listing(tmp_path) == ["demos.npz"]
    for episode, n, off in zip(load_demonstrations(path), LENGTHS, OFFSETS):
        assert_aligned(episode, n, off)


def test_bad_npz_files_are_rejected(tmp_path):
    arrays = {
        "format": np.array(NPZ_FORMAT),
        "obs": np.zeros((7, 2), np.float32),
        "acts": np.zeros(5, np.int64),
        "rews": np.zeros(5, np.float32),
        "lengths": np.array([2, 3]),
        "terminated": np.array([True, False]),
    }
    np.savez(tmp_path / "ok.npz", **arrays)
    assert [len(e) for e in load_demonstrations(tmp_path / "ok.npz")] == [2, 3]

    np.savez(tmp_path / "short_obs.npz", **{**arrays, "obs": np.zeros((5, 2), np.float32)})
    with pytest.raises(ValueError, match="obs has 5 rows"):
        load_demonstrations(tmp_path / "short_obs.npz")
    np.savez(tmp_path / "bad_lengths.npz", **{**arrays, "lengths": np.array([2, 2])})
    with pytest.raises(ValueError, match="acts has 5 rows"):
        load_demonstrations(tmp_path / "bad_lengths.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a demonstrations file"):
        load_demonstrations(tmp_path / "foreign.npz")
    with pytest.raises(FileNotFoundError):
        load_demonstrations(tmp_path / "missing.npz")


# ------------------------------------------------------------------------------------------------------------------
# Duck-typed trajectories and imitation
# ------------------------------------------------------------------------------------------------------------------


def test_duck_typed_trajectories():
    base = make_episode(4, 10)
    last_truncated = [{}, {}, {}, {"TimeLimit.truncated": True}]
    last_terminated = [{}, {}, {}, {"TimeLimit.truncated": False}]
    trajectories = [
        SimpleNamespace(obs=base.obs, acts=base.acts, rews=base.rews.astype(np.float64), infos=last_truncated, terminal=True),
        SimpleNamespace(obs=base.obs, acts=base.acts, rews=base.rews, infos=last_terminated, terminal=True),
        SimpleNamespace(obs=base.obs, acts=base.acts, rews=base.rews, infos=None, terminal=True),
        SimpleNamespace(obs=base.obs, acts=base.acts, rews=base.rews, infos=None, terminal=False),
        base,
    ]
    loaded = load_demonstrations(trajectories)
    assert [e.terminated for e in loaded] == [False, True, True, False, True]
    assert loaded[4] is base
    for episode in loaded:
        assert_aligned(episode, 4, 10)
        assert episode.rews.dtype == np.float32


def test_trajectory_without_rewards_is_rejected():
    base = make_episode(3)
    with pytest.raises(ValueError, match=r"demonstrations\[1\]\.rews"):
        load_demonstrations([base, SimpleNamespace(obs=base.obs, acts=base.acts, infos=None, terminal=True)])
    with pytest.raises(TypeError, match="sequence"):
        load_demonstrations(base)


def test_misaligned_sequence_fails_on_load():
    episodes = make_dataset()
    obs_per_action = episodes[3].obs[:-1]  # per-step obs concatenated with per-step actions
    episodes[3] = SimpleNamespace(obs=obs_per_action, acts=episodes[3].acts, rews=episodes[3].rews, terminal=True, infos=None)
    with pytest.raises(ValueError, match=r"demonstrations\[3\]\.obs.*T\+1"):
        load_demonstrations(episodes)


def test_core_imports_without_imitation():
    code = (
        "import sys; sys.modules['imitation'] = None\n"
        "import sb3_forger.demonstrations as d\n"
        "assert 'imitation' in sys.modules and sys.modules['imitation'] is None\n"
        "assert not [m for m in sys.modules if m.startswith('imitation.') or m == 'datasets']\n"
        "print('ok')\n"
    )
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    result = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def test_missing_datasets_gives_install_hint(tmp_path, monkeypatch):
    # folders are read with HuggingFace datasets alone (imitation is only needed to write them)
    folder = tmp_path / "imitation_dataset"
    folder.mkdir()
    monkeypatch.setitem(sys.modules, "datasets", None)
    with pytest.raises(ImportError, match="pip install datasets"):
        load_demonstrations(folder)


def _imitation_trajectories():
    types = pytest.importorskip("imitation.data.types")
    trajectories = []
    for i, (n, off) in enumerate(zip(LENGTHS, OFFSETS)):
        base = make_episode(n, off)
        infos = [{"step": int(t)} for t in range(n)]
        infos[-1]["TimeLimit.truncated"] = i % 2 == 1  # episodes 1 and 3 were cut by the time limit
        trajectories.append(
            types.TrajectoryWithRew(obs=base.obs, acts=base.acts, infos=np.array(infos), terminal=True, rews=base.rews)
        )
    return types, trajectories


@pytest.mark.imitation
def test_imitation_serialize_round_trip(tmp_path):
    serialize = pytest.importorskip("imitation.data.serialize")
    _, trajectories = _imitation_trajectories()
    plain = pytest.importorskip("imitation.data.types").TrajectoryWithRew(
        obs=make_episode(2, 900).obs, acts=make_episode(2, 900).acts, infos=None, terminal=True, rews=make_episode(2, 900).rews
    )
    serialize.save(tmp_path / "dataset", trajectories + [plain])
    loaded = load_demonstrations(tmp_path / "dataset")
    assert [e.terminated for e in loaded] == [True, False, True, False, True]  # no infos: terminal taken as terminated
    assert loaded[0].obs.dtype == np.float64  # as imitation returns them
    validate_demonstrations(loaded, OBS_SPACE, ACT_SPACE)
    for episode, n, off in zip(loaded, LENGTHS + [2], OFFSETS + [900]):
        assert episode.obs.dtype == np.float32 and episode.acts.dtype == np.int64
        assert_aligned(episode, n, off)
    assert [info["step"] for info in loaded[2].infos] == list(range(LENGTHS[2]))


@pytest.mark.imitation
def test_imitation_folder_errors_name_the_dataset(tmp_path):
    serialize = pytest.importorskip("imitation.data.serialize")
    types = pytest.importorskip("imitation.data.types")
    base = make_episode(3, 0)
    serialize.save(tmp_path / "no_rews", [types.Trajectory(obs=base.obs, acts=base.acts, infos=None, terminal=True)])
    with pytest.raises(ValueError, match=r"^shared_demonstrations\[0\]\.rews is missing"):
        load_demonstrations(tmp_path / "no_rews", name="shared_demonstrations")


@pytest.mark.imitation
def test_imitation_objects_and_dict_obs():
    types, trajectories = _imitation_trajectories()
    loaded = load_demonstrations(trajectories)
    assert [e.terminated for e in loaded] == [True, False, True, False]
    base = make_episode(3, 5)
    dict_traj = types.TrajectoryWithRew(
        obs=types.DictObs({"pos": base.obs, "flag": np.arange(4)}), acts=base.acts, infos=None, terminal=False, rews=base.rews
    )
    (episode,) = load_demonstrations([dict_traj])
    assert isinstance(episode.obs, dict) and set(episode.obs) == {"pos", "flag"}
    assert episode.terminated is False
    assert_aligned(Episode(episode.obs["pos"], episode.acts, episode.rews, False), 3, 5)
    space = spaces.Dict({"pos": OBS_SPACE, "flag": spaces.Discrete(4)})
    validate_demonstrations([episode], space, ACT_SPACE)
    assert episode.obs["flag"].dtype == np.int64

    no_rews = types.Trajectory(obs=base.obs, acts=base.acts, infos=None, terminal=True)
    with pytest.raises(ValueError, match="rews"):
        load_demonstrations([no_rews])


# ------------------------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------------------------


def _replace(episode: Episode, **changes) -> Episode:
    return dataclasses.replace(episode, **changes)


def _with_bad(index: int, **changes):
    def build():
        episodes = make_dataset()
        episodes[index] = _replace(episodes[index], **changes)
        return episodes

    return build


def _obs_with(index: int, step: int, value: float):
    obs = make_dataset()[index].obs.copy()
    obs[step, 1] = value
    return obs


def _rews_with(index: int, step: int, value: float):
    rews = make_dataset()[index].rews.copy()
    rews[step] = value
    return rews


BOX_ACTIONS = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
MULTI_DISCRETE = spaces.MultiDiscrete([3, 2])
IMAGE_SPACE = spaces.Box(0, 255, shape=(2,), dtype=np.uint8)
DICT_SPACE = spaces.Dict({"pos": OBS_SPACE, "vel": OBS_SPACE})


def _dict_dataset(**per_key_changes):
    def build():
        episodes = []
        for episode in make_dataset():
            obs = {"pos": episode.obs, "vel": episode.obs * 2}
            obs.update({k: (v(episode) if callable(v) else v) for k, v in per_key_changes.items()})
            obs = {k: v for k, v in obs.items() if v is not None}
            episodes.append(_replace(episode, obs=obs))
        return episodes

    return build


def _box_actions(shape_tail):
    def build():
        return [_replace(e, acts=np.zeros((len(e), *shape_tail), np.float32)) for e in make_dataset()]

    return build


BAD_CASES = {
    "empty": (lambda: [], OBS_SPACE, ACT_SPACE, r"demonstrations is empty"),
    "all_zero_length": (lambda: [make_episode(0), make_episode(0, 5)], OBS_SPACE, ACT_SPACE, r"zero length"),
    "obs_not_one_longer": (
        _with_bad(3, obs=make_dataset()[3].obs[:-1]),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[3\]\.obs.*T\+1 entries for T actions.*wrong observation",
    ),
    "obs_two_longer": (
        _with_bad(2, obs=np.zeros((LENGTHS[2] + 2, 2), np.float32)),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[2\]\.obs",
    ),
    "rews_length": (_with_bad(1, rews=np.zeros(2, np.float32)), OBS_SPACE, ACT_SPACE, r"demonstrations\[1\]\.rews"),
    "infos_length": (_with_bad(0, infos=[{}]), OBS_SPACE, ACT_SPACE, r"demonstrations\[0\]\.infos"),
    "nan_reward": (
        _with_bad(2, rews=_rews_with(2, 4, np.nan)),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[2\]\.rews.*NaN.*step 4",
    ),
    "inf_obs": (
        _with_bad(3, obs=_obs_with(3, 1, np.inf)),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[3\]\.obs.*NaN or inf.*step 1",
    ),
    "obs_shape": (
        _with_bad(1, obs=np.zeros((LENGTHS[1] + 1, 3), np.float32)),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[1\]\.obs has shape \(2, 3\)",
    ),
    "image_float_values": (
        _with_bad(0, obs=np.full((LENGTHS[0] + 1, 2), 0.5)),
        IMAGE_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.obs.*non-integral.*uint8",
    ),
    "image_out_of_range": (
        _with_bad(0, obs=np.full((LENGTHS[0] + 1, 2), 300.0)),
        IMAGE_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.obs.*bounds",
    ),
    "dict_obs_for_box_space": (_dict_dataset(), OBS_SPACE, ACT_SPACE, r"demonstrations\[0\]\.obs is a dict"),
    "array_obs_for_dict_space": (make_dataset, DICT_SPACE, ACT_SPACE, r"demonstrations\[0\]\.obs is a single array"),
    "dict_missing_key": (_dict_dataset(vel=None), DICT_SPACE, ACT_SPACE, r"demonstrations\[0\]\.obs keys.*missing: \['vel'\]"),
    "dict_extra_key": (
        _dict_dataset(extra=lambda e: e.obs),
        DICT_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.obs keys.*unexpected: \['extra'\]",
    ),
    "dict_key_shape": (
        _dict_dataset(vel=lambda e: np.zeros((len(e) + 1, 5), np.float32)),
        DICT_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.obs\['vel'\] has shape",
    ),
    "dict_key_length": (
        _dict_dataset(vel=lambda e: e.obs[:-1]),
        DICT_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.obs\['vel'\].*T\+1",
    ),
    "continuous_acts_for_discrete": (
        _with_bad(2, acts=np.linspace(0.1, 1.9, LENGTHS[2])),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[2\]\.acts.*continuous.*discretizer.*nearest-action",
    ),
    "two_dim_acts_for_discrete": (
        _with_bad(1, acts=np.zeros((LENGTHS[1], N_ACTIONS))),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[1\]\.acts has shape.*argmax",
    ),
    "discrete_act_too_large": (
        _with_bad(3, acts=np.array([0, 1, N_ACTIONS])),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[3\]\.acts has action 3 at step 2, outside \[0, 3\)",
    ),
    "discrete_act_negative": (
        _with_bad(0, acts=np.array([0, -1, 1, 2])),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[0\]\.acts has action -1 at step 1",
    ),
    "box_act_shape": (_box_actions((3,)), OBS_SPACE, BOX_ACTIONS, r"demonstrations\[0\]\.acts has shape \(4, 3\)"),
    "box_act_flat": (_box_actions(()), OBS_SPACE, BOX_ACTIONS, r"demonstrations\[0\]\.acts has shape \(4,\)"),
    "box_act_nan": (
        lambda: [_replace(e, acts=np.full((len(e), 2), np.nan, np.float32)) for e in make_dataset()],
        OBS_SPACE,
        BOX_ACTIONS,
        r"demonstrations\[0\]\.acts.*NaN",
    ),
    "multidiscrete_shape": (
        lambda: [_replace(e, acts=np.zeros((len(e), 3), np.int64)) for e in make_dataset()],
        OBS_SPACE,
        MULTI_DISCRETE,
        r"demonstrations\[0\]\.acts has shape \(4, 3\)",
    ),
    "multidiscrete_range": (
        lambda: [_replace(e, acts=np.tile([[2, 2]], (len(e), 1))) for e in make_dataset()],
        OBS_SPACE,
        MULTI_DISCRETE,
        r"demonstrations\[0\]\.acts.*outside",
    ),
    "not_an_episode": (
        lambda: [make_episode(2), SimpleNamespace(obs=np.zeros((3, 2)), acts=np.zeros(2), rews=np.zeros(2))],
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[1\].*load_demonstrations",
    ),
    "object_obs": (
        _with_bad(1, obs=np.array([np.zeros(2), np.zeros(3)], dtype=object)),
        OBS_SPACE,
        ACT_SPACE,
        r"demonstrations\[1\]\.obs has dtype object",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_demonstrations_raise(case):
    build, observation_space, action_space, pattern = BAD_CASES[case]
    episodes = build()
    # Episode 0 is valid in most cases: give it float64 obs, which a successful validation would cast to float32.
    if episodes and isinstance(episodes[0], Episode) and not isinstance(episodes[0].obs, dict):
        episodes[0].obs = np.asarray(episodes[0].obs, dtype=np.float64)
    before = [(e.obs.dtype if isinstance(e, Episode) and not isinstance(e.obs, dict) else None) for e in episodes]
    with pytest.raises(ValueError, match=pattern):
        validate_demonstrations(episodes, observation_space, action_space)
    after = [(e.obs.dtype if isinstance(e, Episode) and not isinstance(e.obs, dict) else None) for e in episodes]
    assert after == before  # a failed validation converts nothing


def test_validation_casts_after_success():
    episodes = [make_episode(n, off, dtype=np.float64) for n, off in zip(LENGTHS, OFFSETS)]
    episodes[1] = _replace(
        episodes[1], acts=episodes[1].acts.astype(np.float64).reshape(-1, 1), rews=episodes[1].rews.astype(float)
    )
    validate_demonstrations(episodes, OBS_SPACE, ACT_SPACE)
    for episode, n, off in zip(episodes, LENGTHS, OFFSETS):
        assert episode.obs.dtype == np.float32
        assert episode.acts.dtype == np.int64 and episode.acts.shape == (n,)
        assert episode.rews.dtype == np.float32
        assert_aligned(episode, n, off)

    images = [_replace(e, obs=np.clip(e.obs, 0, 255).astype(np.float64)) for e in make_dataset()]
    validate_demonstrations(images, IMAGE_SPACE, ACT_SPACE)  # integral floats are fine for a uint8 space
    assert images[2].obs.dtype == np.uint8
    np.testing.assert_array_equal(images[2].obs[:, 0], np.clip(np.arange(200, 207), 0, 255))

    box = [_replace(e, acts=np.full((len(e), 2), 0.5, np.float64)) for e in make_dataset()]
    validate_demonstrations(box, OBS_SPACE, BOX_ACTIONS)
    assert box[0].acts.dtype == np.float32 and box[0].acts.shape == (4, 2)


def test_out_of_bounds_box_actions_warn():
    box = [_replace(e, acts=np.full((len(e), 2), 3.0, np.float32)) for e in make_dataset()]
    with pytest.warns(
        UserWarning, match=r"4 demonstration episode.*outside the bounds.*demonstrations\[0\]\.acts \(first at step 0\)"
    ):
        validate_demonstrations(box, OBS_SPACE, BOX_ACTIONS)


# ------------------------------------------------------------------------------------------------------------------
# Collection
# ------------------------------------------------------------------------------------------------------------------


def balancing_policy(obs: np.ndarray) -> int:
    return int(obs[2] + 0.5 * obs[3] > 0)


def test_collect_marks_truncation():
    env = gym.make("CartPole-v1", max_episode_steps=5)
    episodes = collect_episodes(env, balancing_policy, n_episodes=3, seed=0)
    assert len(episodes) == 3
    for episode in episodes:
        assert len(episode) == 5
        assert episode.terminated is False
        assert episode.obs.shape == (6, 4) and episode.acts.shape == (5,) and episode.rews.shape == (5,)
        assert episode.infos[-1]["TimeLimit.truncated"] is True
        assert all("TimeLimit.truncated" not in info for info in episode.infos[:-1])
        # acts[t] was chosen from obs[t]
        np.testing.assert_array_equal(episode.acts, [balancing_policy(o) for o in episode.obs[:-1]])
    first_obs, _ = gym.make("CartPole-v1").reset(seed=0)
    np.testing.assert_array_equal(episodes[0].obs[0], first_obs)
    again = collect_episodes(env, balancing_policy, n_episodes=3, seed=0)
    np.testing.assert_array_equal(again[2].obs, episodes[2].obs)
    validate_demonstrations(episodes, env.observation_space, env.action_space)


def test_collect_marks_termination():
    env = gym.make("CartPole-v1", max_episode_steps=500)
    (episode,) = collect_episodes(env, lambda obs: 0, n_episodes=1, seed=1)
    assert 0 < len(episode) < 50
    assert episode.terminated is True
    assert episode.infos[-1]["TimeLimit.truncated"] is False
    assert abs(episode.obs[-1][2]) > 0.2 or abs(episode.obs[-1][0]) > 2.4  # the final, failed state is kept
    np.testing.assert_array_equal(episode.rews, np.ones(len(episode), np.float32))


class DictObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = spaces.Dict({"state": env.observation_space, "double": env.observation_space})

    def observation(self, observation):
        return {"state": observation, "double": observation * 2}


def test_collect_dict_observations(tmp_path):
    env = DictObservation(gym.make("CartPole-v1", max_episode_steps=4))
    episodes = collect_episodes(env, lambda obs: balancing_policy(obs["state"]), n_episodes=2, seed=3)
    for episode in episodes:
        assert set(episode.obs) == {"state", "double"}
        assert episode.obs["state"].shape == (5, 4)
        np.testing.assert_allclose(episode.obs["double"], 2 * episode.obs["state"])
        np.testing.assert_array_equal(episode.acts, [balancing_policy(o) for o in episode.obs["state"][:-1]])
        assert not episode.terminated
    validate_demonstrations(episodes, env.observation_space, env.action_space)
    save_demonstrations_npz(episodes, tmp_path / "dict.npz")
    loaded = load_demonstrations(tmp_path / "dict.npz")
    np.testing.assert_array_equal(loaded[1].obs["state"], episodes[1].obs["state"])
    assert [e.terminated for e in loaded] == [False, False]


def test_collect_rejects_vec_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    with pytest.raises(TypeError, match="single"):
        collect_episodes(venv, lambda obs: 0, n_episodes=1)


@pytest.mark.imitation
def test_collected_episodes_through_imitation(tmp_path):
    serialize = pytest.importorskip("imitation.data.serialize")
    types = pytest.importorskip("imitation.data.types")
    truncated = collect_episodes(gym.make("CartPole-v1", max_episode_steps=5), balancing_policy, 1, seed=0)
    terminated = collect_episodes(gym.make("CartPole-v1"), lambda obs: 0, 1, seed=1)
    trajectories = [
        types.TrajectoryWithRew(obs=e.obs, acts=e.acts, infos=np.array(e.infos), terminal=True, rews=e.rews)
        for e in truncated + terminated
    ]
    serialize.save(tmp_path / "ds", trajectories)
    loaded = load_demonstrations(tmp_path / "ds")
    assert [e.terminated for e in loaded] == [False, True]
    np.testing.assert_allclose(loaded[0].obs, truncated[0].obs)


# ------------------------------------------------------------------------------------------------------------------
# LunarLander expert
# ------------------------------------------------------------------------------------------------------------------


def _mean_return(env: gym.Env, expert, n_episodes: int, seed: int) -> float:
    return float(np.mean([e.episode_return for e in collect_episodes(env, expert, n_episodes, seed=seed)]))


def test_lunar_lander_expert_discrete():
    pytest.importorskip("Box2D")
    from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id

    env = gym.make(lunar_lander_env_id())
    expert_return = _mean_return(env, LunarLanderExpert(epsilon=0.0), 4, seed=0)
    random_return = _mean_return(env, LunarLanderExpert(epsilon=1.0, seed=0), 4, seed=0)
    assert expert_return > 200
    assert random_return < 0
    assert expert_return - random_return > 200

    expert = LunarLanderExpert(env, epsilon=0.5, seed=7)
    obs, _ = env.reset(seed=0)
    actions = [expert(obs) for _ in range(50)]
    assert all(isinstance(a, int) and 0 <= a < 4 for a in actions)
    expert.seed(7)
    assert [expert(obs) for _ in range(50)] == actions
    assert len(set(actions)) > 1  # half of them are random


def test_lunar_lander_expert_continuous():
    pytest.importorskip("Box2D")
    from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id

    env = gym.make(lunar_lander_env_id(), continuous=True)
    expert = LunarLanderExpert(env)
    assert expert.continuous
    assert _mean_return(env, expert, 2, seed=0) > 200
    obs, _ = env.reset(seed=0)
    action = LunarLanderExpert(env, epsilon=1.0, seed=0)(obs)
    assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match="epsilon"):
        LunarLanderExpert(epsilon=1.5)
    with pytest.raises(ValueError, match="contradicts"):
        LunarLanderExpert(env, continuous=False)


def test_match_image_layout_transposes_channel_last_frames_only():
    from sb3_forger.demonstrations import match_image_layout

    frames = np.arange(3 * 5 * 6 * 3, dtype=np.uint8).reshape(3, 5, 6, 3)  # (T+1, H, W, C)
    episode = Episode(obs=frames, acts=np.array([0, 1]), rews=np.zeros(2), terminated=True)
    channel_first = spaces.Box(0, 255, (3, 5, 6), dtype=np.uint8)
    (matched,) = match_image_layout([episode], channel_first)
    assert matched.obs.shape == (3, 3, 5, 6)
    assert matched.obs[2, 1, 4, 5] == frames[2, 4, 5, 1]
    # already channel-last spaces and vector observations are left alone
    (same,) = match_image_layout([episode], spaces.Box(0, 255, (5, 6, 3), dtype=np.uint8))
    assert same is episode
    vector = Episode(obs=np.zeros((3, 4), np.float32), acts=np.array([0, 1]), rews=np.zeros(2), terminated=True)
    assert match_image_layout([vector], spaces.Box(-1, 1, (4,)))[0] is vector


def test_npz_gets_the_usual_file_permissions(tmp_path):
    import os
    import stat

    from sb3_forger.demonstrations import save_demonstrations_npz

    episode = Episode(obs=np.zeros((3, 4), np.float32), acts=np.array([0, 1]), rews=np.zeros(2), terminated=True)
    umask = os.umask(0o022)
    try:
        save_demonstrations_npz([episode], tmp_path / "d.npz")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(os.stat(tmp_path / "d.npz").st_mode) == 0o644


def test_to_jsonable_converts_numpy_and_applies_other_only_to_foreign_types():
    value = {1: np.int64(3), "arrays": (np.arange(2), np.float32(0.5)), "none": None, "cls": int}
    assert to_jsonable(value) == {"1": 3, "arrays": [[0, 1], 0.5], "none": None, "cls": int}
    converted = to_jsonable(value, other=repr)
    assert converted == {"1": 3, "arrays": [[0, 1], 0.5], "none": None, "cls": "<class 'int'>"}
    assert type(converted["1"]) is int and json.loads(json.dumps(converted)) == converted


def test_library_versions_match_the_imported_packages():
    import sys

    import stable_baselines3
    import torch

    versions = library_versions()
    assert versions["python"] == ".".join(str(part) for part in sys.version_info[:3])
    assert versions["torch"] == torch.__version__ and versions["stable_baselines3"] == stable_baselines3.__version__
    assert versions["numpy"] == np.__version__


# ------------------------------------------------------------------------------------------------------------------
# Safe loading: no object is ever built from a file unless trust_pickle=True
# ------------------------------------------------------------------------------------------------------------------


class WritesMarker:
    """Unpickling or jsonpickle-decoding this calls open(path, "w"): the marker file appears if the payload ran."""

    def __init__(self, path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _close_files(episodes: List[Episode]) -> None:
    """Close the file objects a (trusted) payload left in the infos."""
    for episode in episodes:
        for info in episode.infos or []:
            values = info.values() if isinstance(info, dict) else [info]
            for value in values:
                if hasattr(value, "close"):
                    value.close()


def _legacy_npz(path, infos=None, with_rews: bool = True) -> None:
    """imitation's legacy .npz: 3 episodes of 2, 1 and 3 steps; obs[t] = the global observation number."""
    arrays = {
        "obs": np.arange(9, dtype=np.float32)[:, None],  # 6 steps + 3 final observations
        "acts": np.array([0, 1, 2, 0, 1, 2]),
        "terminal": np.array([True, True, False]),
        "indices": np.array([2, 3]),  # episodes 1 and 2 start at steps 2 and 3
    }
    if with_rews:
        arrays["rews"] = np.arange(6, dtype=np.float32) * 10
    if infos is not None:
        object_infos = np.empty(len(infos), dtype=object)
        object_infos[:] = infos
        arrays["infos"] = object_infos
    np.savez_compressed(path, **arrays)


def test_legacy_npz_with_a_pickle_payload_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "payload_ran"
    path = tmp_path / "evil.npz"
    _legacy_npz(path, infos=[{}, {}, {}, {}, {}, {"x": WritesMarker(marker)}])
    with pytest.raises(PickleRequiredError) as error:
        load_demonstrations(path)
    assert not marker.exists()
    message = str(error.value)
    assert message.startswith(f"{path}: entry 'infos' is an object array") and error.value.path == str(path)
    assert "legacy .npz" in message and "unpickling" in message and "trust_pickle=True" in message
    # the payload is real: an explicit opt-in unpickles it
    episodes = load_demonstrations(path, trust_pickle=True)
    assert marker.exists()
    _close_files(episodes)


def test_legacy_npz_is_read_as_imitation_read_it(tmp_path):
    path = tmp_path / "legacy.npz"
    _legacy_npz(path)  # no infos: nothing needs pickle
    episodes = load_demonstrations(path)
    assert [len(e) for e in episodes] == [2, 1, 3] and [e.terminated for e in episodes] == [True, True, False]
    assert [e.obs[:, 0].tolist() for e in episodes] == [[0, 1, 2], [3, 4], [5, 6, 7, 8]]
    assert [e.acts.tolist() for e in episodes] == [[0, 1], [2], [0, 1, 2]]
    assert [e.rews.tolist() for e in episodes] == [[0, 10], [20], [30, 40, 50]]
    assert all(e.rews.dtype == np.float32 and e.infos is None for e in episodes)

    # trusted infos: the last one's TimeLimit.truncated turns imitation's terminal=True into a truncation
    _legacy_npz(path, infos=[{"t": 0}, {"t": 1}, {"TimeLimit.truncated": True}, {}, {}, {}])
    episodes = load_demonstrations(path, trust_pickle=True)
    assert [e.terminated for e in episodes] == [True, False, False]
    assert [e.infos for e in episodes] == [[{"t": 0}, {"t": 1}], [{"TimeLimit.truncated": True}], [{}, {}, {}]]

    _legacy_npz(path, with_rews=False)
    with pytest.raises(ValueError, match=r"^demos\[0\]\.rews is missing: .*legacy.npz has no rews"):
        load_demonstrations(path, name="demos")


def test_pickle_files_are_refused_and_read_only_when_trusted(tmp_path):
    import pickle

    marker = tmp_path / "payload_ran"
    path = tmp_path / "trajectories.pkl"
    path.write_bytes(pickle.dumps([WritesMarker(marker)]))
    with pytest.raises(PickleRequiredError, match=r"trajectories.pkl: the file is a pickle.*trust_pickle=True"):
        load_demonstrations(path)
    assert not marker.exists()
    good = tmp_path / "good.pkl"
    good.write_bytes(pickle.dumps([make_episode(3, 7)]))
    (episode,) = load_demonstrations(good, trust_pickle=True)
    assert_aligned(episode, 3, 7)


def test_trust_pickle_is_an_explicit_keyword_bool(tmp_path):
    save_demonstrations_npz(make_dataset(), tmp_path / "d.npz")
    with pytest.raises(TypeError, match="trust_pickle must be True or False, got 'yes'"):
        load_demonstrations(tmp_path / "d.npz", trust_pickle="yes")
    with pytest.raises(TypeError):
        load_demonstrations(tmp_path / "d.npz", "demonstrations", True)  # keyword-only: never by position


def _imitation_folder(path, last_infos: List[Dict[str, Any]]) -> None:
    """A folder written by imitation.data.serialize.save: episodes of LENGTHS steps, the given last infos."""
    serialize = pytest.importorskip("imitation.data.serialize")
    types = pytest.importorskip("imitation.data.types")
    trajectories = []
    for n, off, last in zip(LENGTHS, OFFSETS, last_infos):
        base = make_episode(n, off)
        infos = [{"step": t} for t in range(n - 1)] + [last]
        trajectories.append(
            types.TrajectoryWithRew(obs=base.obs, acts=base.acts, infos=np.array(infos), terminal=True, rews=base.rews)
        )
    serialize.save(path, trajectories)


@pytest.mark.imitation
def test_imitation_folder_with_a_jsonpickle_payload_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "payload_ran"
    folder = tmp_path / "evil_dataset"
    # the payload sits in the last info of episode 2, which the loader reads to tell truncations apart
    _imitation_folder(folder, [{}, {}, {"TimeLimit.truncated": False, "x": WritesMarker(marker)}, {}])
    with pytest.raises(PickleRequiredError) as error:
        load_demonstrations(folder)
    assert not marker.exists()
    message = str(error.value)
    assert message.startswith(f"{folder}: infos of episode 2, step {LENGTHS[2] - 1} hold a jsonpickle-encoded object")
    assert "(key 'py/function' at info['x'])" in message and "trust_pickle=True" in message and "to_jsonable" in message
    episodes = load_demonstrations(folder, trust_pickle=True)
    assert marker.exists()
    _close_files(episodes)


class Pose:
    """A plain class instance in an info: jsonpickle stores it as py/object, which only jsonpickle can rebuild."""

    def __init__(self) -> None:
        self.x = 1.0


@pytest.mark.imitation
def test_imitation_folder_numpy_infos_load_without_jsonpickle(tmp_path, monkeypatch):
    # what SB3's VecEnvs put in infos (the final observation, numpy counts), which jsonpickle stores as py/reduce
    counts = {"wood": np.int64(2), "stone": np.int64(0)}  # the second int64 refers back to the first dtype (py/id)
    final = np.arange(8, dtype=np.float32).reshape(2, 4)
    last_infos = [
        {"terminal_observation": final, "TimeLimit.truncated": True},
        {"inventory": counts, "pair": (1, "a"), "flag": np.bool_(True), "frame": np.full((2, 2, 3), 7, np.uint8).T},
        {"x": [np.float32(0.5), final]},
        {"name": np.array(["ab", "c"]), "empty": np.zeros((0, 3))},
    ]
    folder = tmp_path / "numpy_infos"
    _imitation_folder(folder, last_infos)
    monkeypatch.setitem(sys.modules, "jsonpickle", None)  # decoded without jsonpickle
    episodes = load_demonstrations(folder)
    assert [e.terminated for e in episodes] == [False, True, True, True]
    final_info = episodes[0].infos[-1]
    assert final_info["TimeLimit.truncated"] is True and final_info["terminal_observation"].dtype == np.float32
    np.testing.assert_array_equal(final_info["terminal_observation"], [[0, 1, 2, 3], [4, 5, 6, 7]])
    assert final_info["terminal_observation"].flags.writeable
    second = episodes[1].infos[-1]
    assert second["inventory"] == {"wood": 2, "stone": 0} and type(second["inventory"]["stone"]) is np.int64
    assert second["pair"] == (1, "a") and second["flag"] is np.True_
    assert second["frame"].shape == (3, 2, 2) and second["frame"].dtype == np.uint8 and (second["frame"] == 7).all()
    third = episodes[2].infos[-1]
    assert type(third["x"][0]) is np.float32 and third["x"][0] == 0.5
    np.testing.assert_array_equal(third["x"][1], final)
    assert episodes[3].infos[-1]["name"].tolist() == ["ab", "c"] and episodes[3].infos[-1]["empty"].shape == (0, 3)
    assert [info == {"step": t} for t, info in enumerate(episodes[2].infos[:-1])] == [True] * (LENGTHS[2] - 1)


@pytest.mark.imitation
def test_imitation_folder_other_objects_need_trust(tmp_path):
    folder = tmp_path / "object_infos"
    _imitation_folder(folder, [{}, {"pose": [1, Pose()]}, {}, {}])
    with pytest.raises(
        PickleRequiredError,
        match=r"episode 1, step 0 hold a jsonpickle-encoded object \(key 'py/object' at info\['pose'\]\[1\]\) other "
        "than a numpy array or number",
    ):
        load_demonstrations(folder)
    episodes = load_demonstrations(folder, trust_pickle=True)
    assert isinstance(episodes[1].infos[-1]["pose"][1], Pose) and episodes[1].infos[-1]["pose"][1].x == 1.0


@pytest.mark.imitation
def test_hostile_numpy_look_alikes_are_refused(tmp_path):
    datasets = pytest.importorskip("datasets")
    dtype = {
        "py/reduce": [
            {"py/type": "numpy.dtype"},
            {"py/tuple": ["f4", False, True]},
            {"py/tuple": [3, "<", None, None, None, -1, -1, 0]},
        ]
    }
    obj_dtype = {
        "py/reduce": [
            {"py/type": "numpy.dtype"},
            {"py/tuple": ["O8", False, True]},
            {"py/tuple": [3, "|", None, None, None, -1, -1, 63]},
        ]
    }

    def array(shape, dtype, data):
        header = {"py/tuple": [{"py/type": "numpy.ndarray"}, {"py/tuple": [0]}, {"py/b64": "Yg=="}]}
        state = {"py/tuple": [1, {"py/tuple": shape}, dtype, False, {"py/b64": data}]}
        return {"py/reduce": [{"py/function": "numpy.core.multiarray._reconstruct"}, header, state]}

    hostile = {
        "eval": ({"py/reduce": [{"py/function": "builtins.eval"}, {"py/tuple": ["1"]}]}, "py/function"),
        "object dtype": (
            {
                "py/reduce": [
                    {"py/function": "numpy.core.multiarray.scalar"},
                    {"py/tuple": [obj_dtype, {"py/b64": "AAAAAAAAAAA="}]},
                ]
            },
            "py/reduce",
        ),
        "cycle": ([{"py/id": 0}], "py/id"),
        "bare type": ({"py/type": "numpy.ndarray"}, "py/type"),
        "two tags": ({"py/tuple": [1], "py/object": "os.system"}, "py/tuple"),
        "short data": (array([5], dtype, "AAAAAA=="), "py/reduce"),
        "overflowing shape": (array([2**62, 4], dtype, ""), "py/reduce"),
        "unknown dtype": (
            array(
                [1],
                {**dtype, "py/reduce": [dtype["py/reduce"][0], {"py/tuple": ["i3", False, True]}, dtype["py/reduce"][2]]},
                "AAA=",
            ),
            "py/reduce",
        ),
    }
    for label, (value, tag) in hostile.items():
        folder = tmp_path / label.replace(" ", "_")
        row = {
            "obs": [[[0.0], [1.0]]],
            "acts": [[0]],
            "infos": [[json.dumps({"v": value})]],
            "terminal": [True],
            "rews": [[1.0]],
        }
        datasets.Dataset.from_dict(row).save_to_disk(str(folder))
        with pytest.raises(PickleRequiredError, match=rf"\(key '{tag}' at info\['v'\]"):
            load_demonstrations(folder)


@pytest.mark.imitation
def test_imitation_folder_loads_as_imitation_loads_it(tmp_path, monkeypatch):
    serialize = pytest.importorskip("imitation.data.serialize")
    folder = tmp_path / "plain"
    last = [{"TimeLimit.truncated": False}, {"TimeLimit.truncated": True}, {"nested": {"a": [1, 2.5, None]}}, {}]
    _imitation_folder(folder, last)
    expected = [
        SimpleNamespace(obs=t.obs, acts=t.acts, rews=t.rews, terminal=t.terminal, infos=list(t.infos))
        for t in serialize.load(folder)
    ]
    # read with HuggingFace datasets alone: imitation is not needed to load a folder
    for name in [m for m in sys.modules if m == "imitation" or m.startswith("imitation.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "imitation", None)
    loaded = load_demonstrations(folder)
    assert [e.terminated for e in loaded] == [True, False, True, True]
    for episode, reference, n, off in zip(loaded, expected, LENGTHS, OFFSETS):
        for field in ("obs", "acts"):
            ours, theirs = getattr(episode, field), getattr(reference, field)
            assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs)
        assert episode.rews.dtype == np.float32 and np.array_equal(episode.rews, reference.rews)
        assert episode.infos == reference.infos
        assert_aligned(episode, n, off)
    assert loaded[2].infos[-1] == {"nested": {"a": [1, 2.5, None]}}


@pytest.mark.imitation
def test_broken_imitation_folders_name_the_folder(tmp_path):
    datasets = pytest.importorskip("datasets")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DemonstrationFileError, match=r"empty: is a folder but not a readable dataset"):
        load_demonstrations(empty)
    datasets.Dataset.from_dict({"obs": [[[0.0], [1.0]]], "acts": [[0]]}).save_to_disk(str(tmp_path / "partial"))
    with pytest.raises(DemonstrationFileError, match=r"partial: has no columns infos, terminal"):
        load_demonstrations(tmp_path / "partial")
    bad = {"obs": [[[0.0], [1.0]]], "acts": [[0]], "infos": [["{not json"]], "terminal": [True], "rews": [[1.0]]}
    datasets.Dataset.from_dict(bad).save_to_disk(str(tmp_path / "bad_json"))
    with pytest.raises(DemonstrationFileError, match=r"bad_json: infos of episode 0, step 0 are not valid JSON"):
        load_demonstrations(tmp_path / "bad_json")


# ------------------------------------------------------------------------------------------------------------------
# Broken files and wrong sources
# ------------------------------------------------------------------------------------------------------------------


def _arrays() -> Dict[str, np.ndarray]:
    return {
        "format": np.array(NPZ_FORMAT),
        "obs": np.zeros((7, 2), np.float32),
        "acts": np.zeros(5, np.int64),
        "rews": np.zeros(5, np.float32),
        "lengths": np.array([2, 3]),
        "terminated": np.array([True, False]),
    }


def _expect_file_error(path, problem: str) -> None:
    with pytest.raises(DemonstrationFileError) as error:
        load_demonstrations(path)
    assert str(error.value).startswith(f"{path}: ") and error.value.path == str(path), str(error.value)
    assert problem in str(error.value), str(error.value)


def test_broken_npz_files_name_the_file_and_the_problem(tmp_path):
    good = tmp_path / "good.npz"
    save_demonstrations_npz(make_dataset(), good, include_infos=False)
    data = good.read_bytes()

    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    _expect_file_error(tmp_path / "truncated.npz", "truncated or corrupt (BadZipFile")
    (tmp_path / "empty.npz").write_bytes(b"")
    _expect_file_error(tmp_path / "empty.npz", "the file is empty (0 bytes)")
    # damage the compressed data but keep the zip directory: the entry cannot be decompressed
    damaged = bytearray(data)
    damaged[60:100] = b"x" * 40
    (tmp_path / "damaged.npz").write_bytes(bytes(damaged))
    _expect_file_error(tmp_path / "damaged.npz", "cannot be read, the file is truncated or corrupt")

    arrays = _arrays()
    del arrays["terminated"]
    np.savez(tmp_path / "no_terminated.npz", **arrays)
    _expect_file_error(tmp_path / "no_terminated.npz", "missing entry 'terminated'")
    np.savez(tmp_path / "no_format.npz", **{k: v for k, v in _arrays().items() if k != "format"})
    _expect_file_error(tmp_path / "no_format.npz", "missing entry 'format'")
    np.savez(tmp_path / "bad_json.npz", **_arrays(), infos=np.array(["{}", "{}", "{}", "not json", "{}"]))
    _expect_file_error(tmp_path / "bad_json.npz", "infos of episode 1, step 1 are not valid JSON")
    np.savez(tmp_path / "scalar_lengths.npz", **{**_arrays(), "lengths": np.array(5)})
    _expect_file_error(tmp_path / "scalar_lengths.npz", "lengths must be a 1-d array of whole numbers")
    np.savez(tmp_path / "scalar_acts.npz", **{**_arrays(), "acts": np.array(0)})
    _expect_file_error(tmp_path / "scalar_acts.npz", "acts has a scalar but lengths sum to 5")
    np.save(tmp_path / "single.npy", np.zeros(3))
    _expect_file_error(tmp_path / "single.npy", "is a single .npy array")
    (tmp_path / "text.npz").write_text("hello")
    _expect_file_error(tmp_path / "text.npz", "is not a .npz file (no zip header)")
    # DemonstrationFileError is a ValueError: code that caught ValueError still does
    with pytest.raises(ValueError) as error:
        load_demonstrations(tmp_path / "truncated.npz")
    # and it survives pickling (process pools send errors back that way)
    import pickle

    copy = pickle.loads(pickle.dumps(error.value))
    assert type(copy) is DemonstrationFileError and str(copy) == str(error.value) and copy.path == error.value.path


def test_a_dict_source_says_what_is_accepted():
    episode = make_episode(3)
    with pytest.raises(TypeError, match=r"from a dict \(keys \['acts', 'obs'\]\): expected a list of Episode") as error:
        load_demonstrations({"obs": episode.obs, "acts": episode.acts})
    assert "looks like a single episode: pass [Episode(" in str(error.value)
    with pytest.raises(TypeError, match=r"from a dict \(keys \['a'\]\).*\.npz file$"):
        load_demonstrations({"a": 1})


def test_image_layout_errors_say_transpose_with_the_axes():
    space = spaces.Box(0, 255, (3, 8, 6), dtype=np.uint8)  # channel-first (C, H, W), as SB3 sees images
    rng = np.random.default_rng(0)
    hwc = rng.integers(0, 256, (3, 8, 6, 3), dtype=np.uint8)  # 2 steps of channel-last frames
    episode = Episode(obs=hwc, acts=np.array([0, 1]), rews=np.zeros(2), terminated=True)
    with pytest.raises(ValueError, match=r"transpose them, np\.transpose\(obs, \(0, 3, 1, 2\)\)") as error:
        validate_demonstrations([episode], space, ACT_SPACE)
    assert "reshape to" not in str(error.value) and "do not reshape" in str(error.value)
    # the suggested axes give the right pixels: frame t, channel c, row h, column w
    fixed = np.transpose(hwc, (0, 3, 1, 2))
    assert fixed[1, 2, 5, 4] == hwc[1, 5, 4, 2]
    validate_demonstrations([dataclasses.replace(episode, obs=fixed)], space, ACT_SPACE)

    whc = np.transpose(hwc, (0, 2, 1, 3))  # width-first frames (W, H, C)
    with pytest.raises(ValueError, match=r"np\.transpose\(obs, \(0, 3, 2, 1\)\)"):
        validate_demonstrations([dataclasses.replace(episode, obs=whc)], space, ACT_SPACE)
    assert np.array_equal(np.transpose(whc, (0, 3, 2, 1)), fixed)

    flat = hwc.reshape(3, -1)  # flattened observations do need a reshape
    with pytest.raises(ValueError, match=r"reshape to \(3, 3, 8, 6\)"):
        validate_demonstrations([dataclasses.replace(episode, obs=flat)], space, ACT_SPACE)


# ------------------------------------------------------------------------------------------------------------------
# Values beyond float32
# ------------------------------------------------------------------------------------------------------------------


def test_values_beyond_float32_are_refused():
    float32_max = float(np.finfo(np.float32).max)  # 3.4028234663852886e38
    episodes = make_dataset()
    episodes[1] = dataclasses.replace(episodes[1], rews=np.array([1e39]))  # float64, as np.asarray gives it
    with pytest.raises(ValueError, match=r"demonstrations\[1\]\.rews has 1e\+39 at step 0, beyond the range of float32"):
        validate_demonstrations(episodes, OBS_SPACE, ACT_SPACE)
    assert episodes[1].rews.dtype == np.float64  # nothing was cast

    episodes = make_dataset()
    obs = episodes[2].obs.astype(np.float64)
    obs[3, 1] = -1e39
    episodes[2] = dataclasses.replace(episodes[2], obs=obs)
    with pytest.raises(ValueError, match=r"demonstrations\[2\]\.obs has -1e\+39 at step 3, beyond the range of float32"):
        validate_demonstrations(episodes, OBS_SPACE, ACT_SPACE)
    # a float64 observation space holds it
    validate_demonstrations(episodes, spaces.Box(-np.inf, np.inf, (2,), np.float64), ACT_SPACE)
    assert episodes[2].obs[3, 1] == -1e39

    dict_episode = Episode(
        obs={"pos": np.array([[0.0], [2e39]])}, acts=np.array([0]), rews=np.array([float32_max]), terminated=True
    )
    dict_space = spaces.Dict({"pos": spaces.Box(-np.inf, np.inf, (1,), np.float32)})
    with pytest.raises(ValueError, match=r"demonstrations\[0\]\.obs\['pos'\] has 2e\+39 at step 1"):
        validate_demonstrations([dict_episode], dict_space, ACT_SPACE)

    box_actions = spaces.Box(-np.inf, np.inf, (2,), np.float64)  # SB3's buffers store float64 actions as float32
    box_episode = Episode(obs=np.zeros((3, 2)), acts=np.array([[0.0, 0.0], [0.0, 5e38]]), rews=np.zeros(2), terminated=True)
    with pytest.raises(ValueError, match=r"demonstrations\[0\]\.acts has 5e\+38 at step 1"):
        validate_demonstrations([box_episode], OBS_SPACE, box_actions)

    # the largest float32 itself is fine, and stays finite once cast
    edge = Episode(obs=np.full((2, 2), -float32_max), acts=np.array([1]), rews=np.array([float32_max]), terminated=True)
    validate_demonstrations([edge], OBS_SPACE, ACT_SPACE)
    assert np.isfinite(edge.rews).all() and np.isfinite(edge.obs).all() and edge.rews.dtype == np.float32


# ------------------------------------------------------------------------------------------------------------------
# Atomic writes
# ------------------------------------------------------------------------------------------------------------------


def _save_many(path: str, worker: int, repeats: int) -> None:
    """Write ``repeats`` times a 200 kB file made of ``worker`` bytes (a module-level function, for processes)."""
    from sb3_forger.common.files import write_file_atomically

    payload = bytes([worker]) * 200_000
    for _ in range(repeats):
        write_file_atomically(path, lambda file: file.write(payload))


def _assert_one_complete_version(path, n_workers: int) -> None:
    data = path.read_bytes()
    assert len(data) == 200_000 and data[0] < n_workers and data == bytes([data[0]]) * 200_000
    assert _listing(path.parent) == [path.name]  # no temporary file left behind


def test_concurrent_processes_saving_to_one_path_all_succeed(tmp_path):
    import concurrent.futures
    import multiprocessing

    path = tmp_path / "shared.bin"
    n_workers = 8
    context = multiprocessing.get_context("spawn")  # fresh interpreters: no lock inherited mid-use
    with concurrent.futures.ProcessPoolExecutor(n_workers, mp_context=context) as pool:
        results = [pool.submit(_save_many, str(path), worker, 10) for worker in range(n_workers)]
        for result in results:
            result.result(timeout=120)  # re-raises a failed save
    _assert_one_complete_version(path, n_workers)


def test_concurrent_threads_saving_to_one_path_all_succeed(tmp_path):
    import threading

    path = tmp_path / "shared.bin"
    errors: List[BaseException] = []

    def run(worker: int) -> None:
        try:
            _save_many(str(path), worker, 20)
        except BaseException as err:  # noqa: B036 - reported below
            errors.append(err)

    threads = [threading.Thread(target=run, args=(worker,)) for worker in range(16)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    _assert_one_complete_version(path, 16)


def test_atomic_write_leaves_the_process_umask_alone(tmp_path, monkeypatch):
    import stat

    def forbidden(mask):
        # the umask is process-wide: setting it, even for an instant, changes the files other threads create
        raise AssertionError(f"os.umask({mask:o}) called while saving")

    previous = os.umask(0o027)
    try:
        with monkeypatch.context() as patched:
            patched.setattr(os, "umask", forbidden)
            save_demonstrations_npz(make_dataset(), tmp_path / "d.npz")
    finally:
        os.umask(previous)
    assert stat.S_IMODE(os.stat(tmp_path / "d.npz").st_mode) == 0o640  # 0o666 less the umask, as open() gives
