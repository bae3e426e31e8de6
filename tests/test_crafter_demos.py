"""Crafter demonstration tiers (the ``CrafterObtainDiamond`` preset of :mod:`sb3_forger.datasets.presets`) and the
expert benchmark."""

import dataclasses
import importlib.util
import itertools
import json
import os
from typing import Any, Dict, FrozenSet, List, Optional

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark_script
from gymnasium import spaces

import sb3_forger  # noqa: F401  (registers the Crafter ids)
from sb3_forger.datasets import DATASETS
from sb3_forger.datasets.cli import main
from sb3_forger.datasets.presets import ENV_PRESETS, KeepInfoKeys, resolve_env
from sb3_forger.datasets.storage import read_metadata, write_dataset
from sb3_forger.datasets.tiers import collect_demonstrations
from sb3_forger.demonstrations import TRUNCATION_KEY, Episode, load_demonstrations
from sb3_forger.envs.crafter import INVENTORY_KEYS, OBTAIN_DIAMOND_REWARDS
from sb3_forger.hierarchy.crafter import CRAFTER_CRAFT_ACTIONS, CRAFTER_VITALS
from sb3_forger.hierarchy.subgoals import extract_chain, inventories

CRAFTER = importlib.util.find_spec("crafter") is not None
needs_crafter = pytest.mark.skipif(not CRAFTER, reason="crafter is not installed")
ENV_ID = "sb3_forger/CrafterObtainDiamond-v0"

# The ObtainDiamond reward of each achievement, typed from the table in sb3_forger/envs/crafter.py's docstring.
REWARD = {
    "collect_wood": 1,
    "place_table": 2,
    "make_wood_pickaxe": 4,
    "collect_stone": 8,
    "collect_coal": 16,
    "make_stone_pickaxe": 32,
    "place_furnace": 32,
    "collect_iron": 64,
    "make_iron_pickaxe": 128,
    "collect_diamond": 512,
}
# What each achievement needs first (crafter 1.8.3's data.yaml: collect requires / make and place nearby + uses).
NEEDS = {
    "collect_wood": (),
    "place_table": ("collect_wood",),
    "make_wood_pickaxe": ("collect_wood", "place_table"),
    "collect_stone": ("make_wood_pickaxe",),
    "collect_coal": ("make_wood_pickaxe",),
    "make_stone_pickaxe": ("collect_wood", "collect_stone", "place_table"),
    "place_furnace": ("collect_stone", "place_table"),
    "collect_iron": ("make_stone_pickaxe",),
    "make_iron_pickaxe": ("collect_wood", "collect_coal", "collect_iron", "place_table", "place_furnace"),
    "collect_diamond": ("make_iron_pickaxe",),
}


def test_preset_is_found_for_the_crafter_ids():
    for name in (ENV_ID, "CrafterObtainDiamond-v0"):
        env_id, kwargs, preset = resolve_env(name)
        assert env_id == ENV_ID
        assert kwargs == {"max_episode_steps": 3000}
        assert preset is ENV_PRESETS["CrafterObtainDiamond"]
    assert preset.info_keys == ("inventory", "achievements", "discount")
    # crafter's own reward has no preset bands: the id resolves as a plain registered one
    assert resolve_env("sb3_forger/Crafter-v0") == ("sb3_forger/Crafter-v0", {}, None)
    # the namespace is only stripped for this package's ids
    with pytest.raises(ValueError, match="Unknown environment"):
        resolve_env("other/CrafterObtainDiamond-v0")


def test_reward_table_is_the_one_the_bands_were_worked_out_from():
    assert OBTAIN_DIAMOND_REWARDS == REWARD


def test_bands_match_the_reward_arithmetic():
    bands = ENV_PRESETS["CrafterObtainDiamond"].bands
    # low: wood 1 .. wood + table + wood pickaxe + stone + coal = 1 + 2 + 4 + 8 + 16 = 31
    # medium: wood + table + wood pickaxe + stone + stone pickaxe = 1 + 2 + 4 + 8 + 32 = 47
    #         .. 31 + stone pickaxe 32 + furnace 32 + iron 64 = 159
    # high: 159 + iron pickaxe 128 = 287 .. 287 + diamond 512 = 799
    assert bands == {"high": (287.0, 799.0), "medium": (47.0, 159.0), "low": (1.0, 31.0)}
    assert bands["low"][1] < bands["medium"][0] and bands["medium"][1] < bands["high"][0]
    assert all(low <= high for low, high in bands.values())


def _closed_sets() -> List[FrozenSet[str]]:
    """Every set of achievements an episode can end with: each one's prerequisites in the set too."""
    names = list(NEEDS)
    found = []
    for flags in itertools.product((False, True), repeat=len(names)):
        chosen = frozenset(name for name, flag in zip(names, flags) if flag)
        if all(set(NEEDS[name]) <= chosen for name in chosen):
            found.append(chosen)
    return found


def _level(achieved: FrozenSet[str]) -> Optional[str]:
    if "make_iron_pickaxe" in achieved:
        return "high"
    if "make_stone_pickaxe" in achieved or "place_furnace" in achieved:
        return "medium"
    return "low" if achieved else None


def test_every_reachable_return_falls_in_the_band_of_its_level():
    bands = ENV_PRESETS["CrafterObtainDiamond"].bands
    sets = _closed_sets()
    # by hand: nothing, wood, wood + table (3 sets); then with the wood pickaxe, coal or not times: no stone (1), or
    # stone with {}, furnace, stone pickaxe, both, stone pickaxe + iron, all three (6), and with coal also the iron
    # pickaxe and the diamond on top of all three (2): 3 + (1 + 6) + (1 + 6 + 2) = 19
    assert len(sets) == 19 and frozenset(NEEDS) in sets
    for achieved in sets:
        episode_return = sum(REWARD[name] for name in achieved)
        inside = [quality for quality, (low, high) in bands.items() if low <= episode_return <= high]
        expected = _level(achieved)
        assert inside == ([] if expected is None else [expected]), (sorted(achieved), episode_return)


def test_named_crafter_datasets_exist():
    for quality in ("high", "medium", "low"):
        spec = DATASETS[f"crafterobtaindiamond-{quality}"]
        assert spec.env == "CrafterObtainDiamond" and spec.discretize is None


class _InfoEnv(gym.Env):
    observation_space = spaces.Box(0, 1, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {"inventory": {"wood": 0}, "semantic": np.zeros((64, 64))}

    def step(self, action: Any):
        info = {"inventory": {"wood": 1}, "semantic": np.zeros((64, 64)), "discount": 1.0}
        return np.zeros(1, np.float32), 0.0, False, False, info


def test_keep_info_keys_drops_the_other_entries():
    env = KeepInfoKeys(_InfoEnv(), ("inventory", "discount", "achievements"))
    _, info = env.reset(seed=0)
    assert info == {"inventory": {"wood": 0}}
    _, _, _, _, info = env.step(0)
    assert info == {"inventory": {"wood": 1}, "discount": 1.0}


def _dict_episode() -> Episode:
    obs: Dict[str, np.ndarray] = {"pov": np.zeros((3, 4, 4, 3), np.uint8), "inventory": np.zeros((3, 2), np.float32)}
    return Episode(obs=obs, acts=np.array([0, 1]), rews=np.array([0.0, 1.0], np.float32), terminated=True)


def test_dict_observations_are_written_as_npz(tmp_path):
    data_path, meta_path = write_dataset([_dict_episode()], tmp_path / "d", fmt="auto")
    assert data_path == str(tmp_path / "d.npz") and meta_path == str(tmp_path / "d.json")
    assert read_metadata(data_path)["storage"] == "npz"
    with pytest.raises(ValueError, match="cannot store Dict observations.*npz"):
        write_dataset([_dict_episode()], tmp_path / "e", fmt="imitation")
    assert not os.path.exists(tmp_path / "e")


def test_bad_input_is_rejected_before_recording(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="Unknown quality 'great': choose one of high, medium, low"):
        collect_demonstrations(ENV_ID, out, 1, quality="great", fmt="npz")
    with pytest.raises(ValueError, match="no preset quality bands"):
        collect_demonstrations("sb3_forger/Crafter-v0", out, 1, quality="high", fmt="npz")
    with pytest.raises(SystemExit) as exit_info:
        main(["collect-demos", "--env", ENV_ID, "--quality", "great", "--episodes", "1", "--out", str(out)])
    assert exit_info.value.code == 2 and "invalid choice: 'great'" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "out") and not os.path.exists(tmp_path / "out.npz")


@needs_crafter
def test_imitation_format_is_refused_for_crafter(tmp_path):
    pytest.importorskip("imitation.data.serialize")
    with pytest.raises(ValueError, match="cannot store Dict observations"):
        collect_demonstrations(ENV_ID, tmp_path / "out", 1, quality="high", fmt="imitation")
    assert os.listdir(tmp_path) == []


def _short_preset(monkeypatch: pytest.MonkeyPatch, max_episode_steps: int) -> None:
    preset = ENV_PRESETS["CrafterObtainDiamond"]
    monkeypatch.setitem(
        ENV_PRESETS, preset.name, dataclasses.replace(preset, env_kwargs={"max_episode_steps": max_episode_steps})
    )


@needs_crafter
def test_tiny_recording_keeps_the_inventories(tmp_path, monkeypatch, capsys):
    _short_preset(monkeypatch, 120)
    out = tmp_path / "crafter"
    # the noise-free expert (no --quality: no noise) for one 120-step episode, format auto
    argv = ["collect-demos", "--env", ENV_ID, "--return-range", "0", "799", "--episodes", "1", "--out", str(out)]
    assert main(argv + ["--no-progress"]) == 0
    assert "wrote 1 episodes" in capsys.readouterr().out
    path = str(out) + ".npz"
    meta = read_metadata(path)
    assert meta["storage"] == "npz" and meta["env_kwargs"] == {"max_episode_steps": 120}
    assert meta["info_keys"] == ["inventory", "achievements", "discount"]
    (episode,) = load_demonstrations(path)
    n = len(episode)
    assert episode.obs["pov"].shape == (n + 1, 64, 64, 3) and episode.obs["pov"].dtype == np.uint8
    assert episode.obs["inventory"].shape == (n + 1, 16)
    assert set(episode.infos[0]) == {"inventory", "achievements", "discount"}
    assert set(episode.infos[-1]) == {"inventory", "achievements", "discount", TRUNCATION_KEY}
    if not episode.terminated:
        assert n == 120 and episode.infos[-1][TRUNCATION_KEY] is True

    # the return is the reward table summed over the achievements of the last step
    achieved = [name for name, count in episode.infos[-1]["achievements"].items() if count > 0 and name in REWARD]
    assert episode.episode_return == sum(REWARD[name] for name in achieved)
    assert "collect_wood" in achieved  # a tree is never more than a few dozen steps away

    # both inventory sources: the Dict observation (exact, with its item names) and the infos (after each step)
    from_obs, names = inventories(episode, keys=INVENTORY_KEYS)
    from_infos, info_names = inventories(episode, obs_key=None, keys=INVENTORY_KEYS)
    assert names == info_names == list(INVENTORY_KEYS)
    np.testing.assert_array_equal(from_obs[1:], from_infos[1:])
    assert from_obs[0, INVENTORY_KEYS.index("health")] == 9 and from_infos[0].sum() == 0
    wood = INVENTORY_KEYS.index("wood")
    assert [int(row[wood]) for row in from_obs[1:]] == [info["inventory"]["wood"] for info in episode.infos]

    chain = extract_chain(
        load_demonstrations(path), keys=INVENTORY_KEYS, ignore=CRAFTER_VITALS, craft_actions=CRAFTER_CRAFT_ACTIONS
    )
    chain_infos = extract_chain(
        load_demonstrations(path), obs_key=None, ignore=CRAFTER_VITALS, craft_actions=CRAFTER_CRAFT_ACTIONS
    )
    assert [(s.item, s.count, s.actions) for s in chain] == [(s.item, s.count, s.actions) for s in chain_infos]
    assert chain[0].item == "wood"
    if "make_wood_pickaxe" in achieved:
        assert "wood_pickaxe" in [s.item for s in chain]


@needs_crafter
def test_high_tier_reaches_the_iron_pickaxe(tmp_path):
    path, meta = collect_demonstrations(ENV_ID, tmp_path / "high", 1, quality="high", seed=0, max_tries=5)
    assert path.endswith("high.npz") and meta["tier"] == "high" and meta["return_band"] == [287.0, 799.0]
    (episode,) = load_demonstrations(path)
    assert episode.episode_return in (287.0, 799.0)
    chain = extract_chain([episode], keys=INVENTORY_KEYS, ignore=CRAFTER_VITALS)
    assert {"wood_pickaxe", "stone_pickaxe", "iron_pickaxe"} <= {s.item for s in chain}


# ----------------------------------------------------------------------------------------------------------------
# benchmarks/crafter_expert.py
# ----------------------------------------------------------------------------------------------------------------


def _script() -> Any:
    return load_benchmark_script("crafter_expert")


def test_benchmark_summary_counts_by_hand():
    script = _script()
    episodes = [
        {
            "length": 300,
            "return": 799.0,
            "died": False,
            "first_step": {"collect_wood": 5, "collect_diamond": 300},
            "seconds": 2.0,
        },
        {"length": 50, "return": 1.0, "died": True, "first_step": {"collect_wood": 9}, "seconds": 1.0},
        {"length": 1000, "return": 0.0, "died": False, "first_step": {}, "seconds": 4.0},
    ]
    summary = script.summarise(episodes, max_episode_steps=1000)
    assert summary["success"]["collect_wood"] == 2 and summary["success"]["collect_diamond"] == 1
    assert summary["success"]["place_table"] == 0 and len(summary["success"]) == 10
    assert summary["deaths"] == 1 and summary["truncated"] == 1
    assert summary["length_mean"] == pytest.approx(1350 / 3) and summary["return_mean"] == pytest.approx(800 / 3)
    assert summary["seconds"] == 7.0


@needs_crafter
def test_benchmark_world_seeds_are_the_envs(tmp_path):
    script = _script()
    env = gym.make(ENV_ID, area=(16, 16))  # the world seed does not depend on the size; a small world is quick
    env.reset(seed=1000)
    assert env.unwrapped.crafter_env._seed == script.world_seed(1000)
    env.reset(seed=0)
    first = env.unwrapped.crafter_env._seed
    env.reset()  # a reset without a seed continues the stream, as the demonstration recording does
    assert [first, env.unwrapped.crafter_env._seed] == script.demo_world_seeds(0, 2)
    env.close()


@needs_crafter
def test_benchmark_writes_each_episode_and_resumes(tmp_path, capsys):
    script = _script()
    out = str(tmp_path / "expert.json")
    argv = ["--episodes", "1", "--max-episode-steps", "15", "--noise", "0", "--demo-worlds", "5", "--out", out]
    assert script.main(argv) == 0
    with open(out) as file:
        report = json.load(file)
    config = report["configs"]["noise=0"]
    (episode,) = config["episodes"]
    assert episode["seed"] == 1000 and episode["length"] == 15 and episode["world_seed"] == script.world_seed(1000)
    assert config["summary"]["n_episodes"] == 1 and config["demo_world_overlap"] == 0
    assert report["settings"] == {"env_id": ENV_ID, "first_seed": 1000, "max_episode_steps": 15}
    capsys.readouterr()
    assert script.main(argv) == 0  # resumed: nothing left to play
    assert "seed 1000" not in capsys.readouterr().out
    with open(out) as file:
        assert json.load(file)["configs"]["noise=0"]["episodes"] == [episode]
    assert script.main(["--episodes", "1", "--max-episode-steps", "20", "--out", out]) == 1
    assert "--restart" in capsys.readouterr().err
