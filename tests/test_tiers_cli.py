import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from sb3_forger.datasets.cli import main
from sb3_forger.datasets.presets import ENV_PRESETS, resolve_env
from sb3_forger.datasets.storage import read_metadata, write_dataset
from sb3_forger.datasets.tiers import BandNotReachedError, collect_demonstrations, collect_in_band
from sb3_forger.demonstrations import Episode, load_demonstrations
from sb3_forger.experts import CartPoleExpert
from sb3_forger.experts.noise import NoisyExpert


def _box2d_available() -> bool:
    try:
        import Box2D  # noqa: F401
    except ImportError:
        return False
    return True


def _imitation_available() -> bool:
    try:
        import imitation.data.serialize  # noqa: F401
    except ImportError:
        return False
    return True


def _listing(folder):
    return sorted(os.listdir(folder)) if os.path.isdir(folder) else []


def test_noisy_expert_modes():
    space = gym.spaces.Discrete(2)
    expert = NoisyExpert(lambda obs: 1, space, "epsilon", level=0.0, seed=0)
    assert {expert(None) for _ in range(50)} == {1}
    expert.level = 1.0
    assert {expert(None) for _ in range(100)} == {0, 1}
    box = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    perturbed = NoisyExpert(lambda obs: np.array([0.9, 0.0], np.float32), box, "perturb", level=0.5, seed=0)
    actions = np.array([perturbed(None) for _ in range(200)])
    assert np.all(actions <= 1.0) and np.all(actions >= -1.0) and actions[:, 1].std() > 0.2
    counter = iter(range(1000))
    sticky = NoisyExpert(lambda obs: next(counter) % 2, space, "perturb", level=1.0)  # alternates 0, 1, ... unless sticky
    sticky.start_episode()
    assert [sticky(None) for _ in range(5)] == [0, 0, 0, 0, 0]
    broken = NoisyExpert(lambda obs: 1, space, "broken", level=1.0, max_episode_steps=20, seed=0)
    broken.start_episode()
    assert broken.broken
    with pytest.raises(ValueError, match="Unknown noise mode"):
        NoisyExpert(lambda obs: 1, space, "loud")


CLASSIC = [(name, quality) for name in ("CartPole", "MountainCar", "Acrobot") for quality in ("high", "medium", "low")]


@pytest.mark.parametrize("name, quality", CLASSIC)
def test_classic_tier_episodes_fall_in_the_band(name, quality):
    preset = ENV_PRESETS[name]
    env = gym.make(preset.env_ids[0])
    band = preset.bands[quality]
    from sb3_forger.datasets.tiers import INITIAL_LEVELS

    episodes, report = collect_in_band(
        env, preset.expert(env, 0), 2, band=band, initial_level=INITIAL_LEVELS[quality], seed=0, max_tries=100
    )
    returns = [episode.episode_return for episode in episodes]
    assert len(episodes) == 2 and all(band[0] <= r <= band[1] for r in returns), returns
    assert report["tries"] >= 2 and len(report["levels"]) == 2


@pytest.mark.skipif(not _box2d_available(), reason="Box2D is not installed")
@pytest.mark.parametrize("quality, band", [("high", (100, 200)), ("medium", (0, 100)), ("low", (-100, 0))])
def test_lunar_lander_tiers_are_the_papers(tmp_path, quality, band):
    assert ENV_PRESETS["LunarLander"].bands[quality] == band
    path, meta = collect_demonstrations("LunarLander-v2", tmp_path / "ll", 2, quality=quality, seed=0, fmt="npz")
    returns = [episode.episode_return for episode in load_demonstrations(path)]
    assert all(band[0] <= r <= band[1] for r in returns)
    assert meta["tier"] == quality and meta["return_band"] == list(band)


@pytest.mark.skipif(not _box2d_available(), reason="Box2D is not installed")
def test_discretized_lunar_lander_continuous(tmp_path):
    path, meta = collect_demonstrations(
        "LunarLanderContinuous-v2", tmp_path / "llc", 2, quality="medium", discretize="lunar-lander-4", seed=0, fmt="npz"
    )
    assert meta["env_kwargs"] == {"continuous": True}
    assert meta["discretizer"]["name"] == "lunar-lander-4" and 0 <= meta["discretizer"]["mean_distance"] <= 1
    episodes = load_demonstrations(path)
    assert all(ep.acts.dtype.kind == "i" and set(ep.acts.tolist()) <= {0, 1, 2, 3} for ep in episodes)
    assert sum(len(ep) for ep in episodes) == meta["discretizer"]["n_transitions"]


FORMATS = ["npz", pytest.param("imitation", marks=pytest.mark.imitation)]


@pytest.mark.parametrize("fmt", FORMATS)
def test_alignment_and_truncation_survive_save_load(tmp_path, fmt):
    if fmt == "imitation" and not _imitation_available():
        pytest.skip("imitation is not installed")
    # noiseless CartPole expert: 500-step episodes that end by the time limit
    path, meta = collect_demonstrations("CartPole-v1", tmp_path / "cp", 2, seed=0, fmt=fmt)
    episodes = load_demonstrations(path)
    expert = CartPoleExpert()
    assert len(episodes) == 2 and meta["n_transitions"] == 1000 and meta["n_truncated"] == 2
    for episode in episodes:
        assert episode.obs.shape == (501, 4) and episode.acts.shape == (500,) and episode.rews.shape == (500,)
        # the right observation is paired with the right action: the expert's action is a function of obs[t]
        assert [expert.control(np.asarray(o, np.float64)) for o in episode.obs[:-1]] == episode.acts.tolist()
        assert not episode.terminated and episode.infos[-1]["TimeLimit.truncated"] is True


def test_terminated_episode_keeps_its_flag(tmp_path):
    path, meta = collect_demonstrations("MountainCar-v0", tmp_path / "mc", 1, seed=0, fmt="npz")
    (episode,) = load_demonstrations(path)
    assert episode.terminated and episode.infos[-1]["TimeLimit.truncated"] is False and meta["n_terminated"] == 1


def test_metadata_round_trips(tmp_path):
    episode = Episode(obs=np.zeros((3, 2)), acts=np.array([0, 1]), rews=np.array([1.0, -0.5]), terminated=True, infos=[{}, {}])
    extra = {"env_id": "X-v0", "expert": "me", "noise": {"mode": "epsilon", "level_mean": 0.25}, "seed": 3, "tier": "low"}
    data_path, meta_path = write_dataset([episode], tmp_path / "d", extra, fmt="npz")
    assert data_path.endswith("d.npz") and meta_path.endswith("d.json")
    meta = read_metadata(data_path)
    assert {key: meta[key] for key in extra} == extra
    assert meta["n_episodes"] == 1 and meta["n_transitions"] == 2 and meta["return_mean"] == 0.5
    with open(meta_path) as file:
        assert meta["episode_returns"] == [0.5] and meta == json.load(file)
    with pytest.raises(FileExistsError, match="already exists"):
        write_dataset([episode], tmp_path / "d", extra, fmt="npz")
    write_dataset([episode], tmp_path / "d", {"seed": 4}, fmt="npz", overwrite=True)
    assert read_metadata(tmp_path / "d.npz")["seed"] == 4


def _two_datasets():
    """A 1-episode dataset of 2 steps (return 0.5) and a 2-episode one of 1 step each (returns 2)."""
    one = Episode(obs=np.zeros((3, 2)), acts=np.array([0, 1]), rews=np.array([1.0, -0.5]), terminated=True, infos=[{}, {}])
    two = Episode(obs=np.ones((2, 2)), acts=np.array([1]), rews=np.array([2.0]), terminated=False, infos=[{}])
    return [one], [two, two]


@pytest.mark.parametrize("fmt", FORMATS)
def test_overwrite_replaces_a_dataset_whole_and_leaves_nothing_beside_it(tmp_path, fmt):
    if fmt == "imitation" and not _imitation_available():
        pytest.skip("imitation is not installed")
    old, new = _two_datasets()
    data_path, _ = write_dataset(old, tmp_path / "d", {"seed": 3}, fmt=fmt)
    write_dataset(new, tmp_path / "d", {"seed": 4}, fmt=fmt, overwrite=True)
    meta = read_metadata(data_path)
    assert (meta["seed"], meta["n_episodes"], meta["episode_returns"]) == (4, 2, [2.0, 2.0])
    assert [len(episode) for episode in load_demonstrations(data_path)] == [1, 1]
    assert _listing(tmp_path) == (["d"] if fmt == "imitation" else ["d.json", "d.npz"])


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_failed_overwrite_keeps_the_old_dataset(tmp_path, fmt, monkeypatch):
    import sb3_forger.datasets.storage as storage

    if fmt == "imitation" and not _imitation_available():
        pytest.skip("imitation is not installed")
    old, new = _two_datasets()
    data_path, _ = write_dataset(old, tmp_path / "d", {"seed": 3}, fmt=fmt)

    def full_disk(*args, **kwargs):
        raise OSError("No space left on device")

    monkeypatch.setattr(storage, "_quiet_save" if fmt == "imitation" else "save_demonstrations_npz", full_disk)
    with pytest.raises(OSError, match="No space left on device"):
        write_dataset(new, tmp_path / "d", {"seed": 4}, fmt=fmt, overwrite=True)
    assert read_metadata(data_path)["seed"] == 3
    assert [len(episode) for episode in load_demonstrations(data_path)] == [2]
    assert _listing(tmp_path) == (["d"] if fmt == "imitation" else ["d.json", "d.npz"])


def test_auto_format_falls_back_to_npz_without_imitation(tmp_path, monkeypatch):
    import sb3_forger.datasets.storage as storage

    monkeypatch.setattr(storage, "_imitation_available", lambda: False)
    with pytest.warns(UserWarning, match="npz"):
        path, _ = collect_demonstrations("CartPole-v1", tmp_path / "cp", 1, quality="low", seed=0)
    assert path.endswith(".npz") and os.path.isfile(path)
    with pytest.raises(ImportError, match="npz"):
        collect_demonstrations("CartPole-v1", tmp_path / "cp2", 1, seed=0, fmt="imitation")


@pytest.mark.imitation
def test_forger_dqn_accepts_the_dataset_folder(tmp_path):
    if not _imitation_available():
        pytest.skip("imitation is not installed")
    from sb3_forger import ForgERDQN

    path, meta = collect_demonstrations("CartPole-v1", tmp_path / "cp", 2, quality="medium", seed=0, fmt="imitation")
    assert os.path.isfile(os.path.join(path, "metadata.json")) and meta["storage"] == "imitation"
    model = ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations=path, buffer_size=1000, learning_starts=0)
    model.pretrain(2)


def test_bad_input_fails_clearly_and_writes_nothing(tmp_path):
    out = tmp_path / "out" / "ds"
    with pytest.raises(ValueError, match="Unknown environment 'NoSuchEnv-v0'"):
        collect_demonstrations("NoSuchEnv-v0", out, 2, quality="medium", fmt="npz")
    with pytest.raises(BandNotReachedError, match=r"only 0 of 2 episodes fell in the return band \[600, 700\] after 4 tries"):
        collect_demonstrations("CartPole-v1", out, 2, return_range=(600, 700), max_tries=4, fmt="npz")
    with pytest.raises(ValueError, match="maps 1-d continuous"):
        collect_demonstrations("CartPole-v1", out, 2, discretize="lunar-lander-4", fmt="npz")
    with pytest.raises(ValueError, match="Unknown quality"):
        collect_demonstrations("CartPole-v1", out, 2, quality="great", fmt="npz")
    with pytest.raises(ValueError, match="no preset quality bands"):
        collect_demonstrations("MountainCarContinuous-v0", out, 2, quality="high", fmt="npz")
    with pytest.raises(ValueError, match="no scripted expert"):
        collect_demonstrations("MountainCarContinuous-v0", out, 2, return_range=(0, 1), fmt="npz")
    assert _listing(tmp_path / "out") == []


def test_resolve_env_handles_both_gymnasium_versions():
    env_id, kwargs, preset = resolve_env("LunarLander-v2")
    assert env_id in ("LunarLander-v2", "LunarLander-v3") and env_id in gym.registry and kwargs == {}
    env_id, kwargs, preset = resolve_env("LunarLanderContinuous-v3")
    assert kwargs == {"continuous": True} and preset.discretizer == "lunar-lander-4"
    assert resolve_env("MountainCarContinuous-v0") == ("MountainCarContinuous-v0", {}, None)


def test_cli_collect_and_inspect(tmp_path, capsys):
    out = str(tmp_path / "cp-medium")
    assert main(["collect-demos", "--env", "CartPole-v1", "--quality", "medium", "--episodes", "2", "--out", out,
                 "--format", "npz", "--seed", "1", "--no-progress"]) == 0  # fmt: skip
    assert "wrote 2 episodes" in capsys.readouterr().out
    meta = read_metadata(out + ".npz")
    assert meta["seed"] == 1 and meta["env_id"] == "CartPole-v1" and meta["versions"]["sb3_forger"]
    assert all(200 <= r <= 400 for r in meta["episode_returns"])
    # an existing dataset is not overwritten
    assert main(["collect-demos", "--env", "CartPole-v1", "--episodes", "1", "--out", out, "--format", "npz"]) == 1
    assert "already exists" in capsys.readouterr().err
    argv = ["inspect-demos", out + ".npz", "--bins", "3"]
    try:
        import matplotlib  # noqa: F401

        argv += ["--plot", str(tmp_path / "hist.png")]
    except ImportError:
        pass
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "tier: medium" in printed and "return histogram (2 episodes" in printed
    if "--plot" in argv:
        assert (tmp_path / "hist.png").stat().st_size > 0


def test_cli_module_entry_point(tmp_path):
    out = str(tmp_path / "ac")
    result = subprocess.run(
        [sys.executable, "-m", "sb3_forger.datasets.cli", "collect-demos", "--env", "Acrobot-v1", "--quality", "low",
         "--episodes", "1", "--out", out, "--format", "npz", "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert os.path.isfile(out + ".npz") and os.path.isfile(out + ".json")
    assert main(["collect-demos", "--env", "Nope-v9", "--episodes", "1", "--out", out + "x"]) == 1
    assert not os.path.exists(out + "x") and not os.path.exists(out + "x.npz")
