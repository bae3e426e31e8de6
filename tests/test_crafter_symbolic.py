"""Tests for Crafter's symbolic observation (:mod:`sb3_forger.envs.crafter_symbolic`)."""

import dataclasses
import warnings
from typing import Any, Dict, List, Optional, Tuple

import pytest

crafter = pytest.importorskip("crafter")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.utils.env_checker import check_env as gymnasium_check_env  # noqa: E402

import sb3_forger  # noqa: E402, F401  (registers the ids)
from sb3_forger.envs.crafter import ACTION_NAMES, CRAFTER_ENV_IDS, INVENTORY_KEYS, CrafterEnv  # noqa: E402
from sb3_forger.envs.crafter_symbolic import LOCAL_VIEW_CHANNELS, CrafterSymbolicEnv  # noqa: E402

SMALL_AREA = (16, 16)
TRAJECTORY_AREA = (32, 32)
A = {name: i for i, name in enumerate(ACTION_NAMES)}
# The layout, typed from the docstring: crafter's 12 materials in constants.materials order, the 5 objects, the
# ripeness flag; the view is 9 cells wide and 7 high (crafter's 9x9 view less its 2 inventory rows).
MATERIALS = ["water", "grass", "stone", "path", "sand", "tree", "lava", "coal", "iron", "diamond", "table", "furnace"]
OBJECTS = ["cow", "zombie", "skeleton", "arrow", "plant"]
CHANNEL = {name: i for i, name in enumerate(MATERIALS + OBJECTS + ["plant_ripe"])}
HEIGHT, WIDTH, CENTRE_ROW, CENTRE_COL = 7, 9, 3, 4
SYMBOLIC_IDS = ("sb3_forger/CrafterSymbolicObtainDiamond-v0", "sb3_forger/CrafterSymbolic-v0")


def make_env(**kwargs: Any) -> CrafterSymbolicEnv:
    return CrafterSymbolicEnv(**{"area": SMALL_AREA, **kwargs})


def inventory_vector(info: Dict[str, Any]) -> np.ndarray:
    return np.array([info["inventory"][k] for k in INVENTORY_KEYS], dtype=np.float32)


def quiet_grass(env: CrafterSymbolicEnv) -> Tuple[Any, Any]:
    """Remove every creature but the player and lay grass on the whole world."""
    world, player = env.crafter_env._world, env.crafter_env._player
    for obj in world.objects:
        if obj is not player:
            world.remove(obj)
    for x in range(world.area[0]):
        for y in range(world.area[1]):
            world[(x, y)] = "grass"
    return world, player


def wall_in(world: Any, cell: Tuple[int, int], material: str = "stone") -> None:
    """Surround a cell with ``material`` so a creature on it cannot move."""
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        world[(cell[0] + dx, cell[1] + dy)] = material


def expected_view(world: Any, player_pos: np.ndarray) -> np.ndarray:
    """The local view worked out cell by cell through crafter's own ``world[pos]`` accessor."""
    view = np.zeros((HEIGHT, WIDTH, len(CHANNEL)), np.float32)
    for row in range(HEIGHT):
        for col in range(WIDTH):
            pos = (int(player_pos[0]) + col - CENTRE_COL, int(player_pos[1]) + row - CENTRE_ROW)
            material, obj = world[pos]  # (None, None) outside the world
            if material is not None:
                view[row, col, CHANNEL[material]] = 1.0
            if obj is not None and type(obj).__name__ != "Player":
                view[row, col, CHANNEL[type(obj).__name__.lower()]] = 1.0
                if type(obj).__name__ == "Plant" and obj.grown > 300:
                    view[row, col, CHANNEL["plant_ripe"]] = 1.0
    return view


def test_spaces_and_channel_layout():
    env = make_env()
    assert tuple(CHANNEL) == LOCAL_VIEW_CHANNELS
    assert list(LOCAL_VIEW_CHANNELS[:12]) == list(crafter.constants.materials)
    space = env.observation_space
    assert set(space.spaces) == {"local_view", "inventory", "facing", "daylight", "sleeping"}
    assert space["local_view"] == gym.spaces.Box(0, 1, (7, 9, 18), np.float32)
    assert space["inventory"] == CrafterEnv(area=SMALL_AREA).observation_space["inventory"]
    assert space["facing"] == gym.spaces.Box(0, 1, (4,), np.float32)
    assert space["daylight"] == gym.spaces.Box(0, 1, (1,), np.float32)
    assert space["sleeping"] == gym.spaces.Box(0, 1, (1,), np.float32)
    # a wider, taller view: 11 cells across, 11 - ceil(16 items / 11) = 9 rows
    assert make_env(view=(11, 11)).observation_space["local_view"].shape == (9, 11, 18)


def test_hand_built_world_shows_in_the_right_cells():
    env = make_env()
    env.reset(seed=0)
    world, player = quiet_grass(env)
    x, y = int(player.pos[0]), int(player.pos[1])
    world[(x - 1, y)] = "tree"  # left of the player: row 3, column 3
    zombie_cell = (x, y + 2)  # two cells below: row 5, column 4
    wall_in(world, zombie_cell)
    world.add(crafter.objects.Zombie(world, zombie_cell, player))
    sapling_cell, ripe_cell = (x + 2, y - 2), (x - 3, y - 3)  # row 1, column 6 and row 0, column 1
    world.add(crafter.objects.Plant(world, sapling_cell))
    ripe = crafter.objects.Plant(world, ripe_cell)
    ripe.grown = 500
    world.add(ripe)
    cow_cell = (x + 4, y + 3)  # row 6, column 8, the bottom-right corner
    wall_in(world, cow_cell, "water")  # two of its walls are in the view: row 5, column 8 and row 6, column 7
    world.add(crafter.objects.Cow(world, cow_cell))

    obs, _, _, _, _ = env.step(A["noop"])
    view = obs["local_view"]
    assert view.dtype == np.float32 and view.shape == (7, 9, 18)
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["tree"]]), [[3, 3]])
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["zombie"]]), [[5, 4]])
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["plant"]]), [[0, 1], [1, 6]])
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["plant_ripe"]]), [[0, 1]])
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["cow"]]), [[6, 8]])
    for name in ("skeleton", "arrow"):
        assert not view[..., CHANNEL[name]].any()
    # the stone walls around the zombie: above it (row 4), beside it (row 5, columns 3 and 5), below it (row 6)
    np.testing.assert_array_equal(np.argwhere(view[..., CHANNEL["stone"]]), [[4, 4], [5, 3], [5, 5], [6, 4]])
    # everything else is grass: 63 cells less the tree, the 4 stones and the 2 water cells
    assert view[..., CHANNEL["grass"]].sum() == 63 - 1 - 4 - 2
    # the player's own cell shows the grass it stands on and no object
    assert view[3, 4, CHANNEL["grass"]] == 1 and view[3, 4].sum() == 1
    # the zombie's cell: the grass under it and the zombie
    assert view[5, 4].sum() == 2 and view[5, 4, CHANNEL["grass"]] == 1


@pytest.mark.parametrize("corner", ["top_left", "bottom_right"])
def test_cells_beyond_the_world_edge_are_zero(corner: str):
    env = make_env()
    env.reset(seed=0)
    world, player = env.crafter_env._world, env.crafter_env._player
    # 16x16 world: at (1, 1) the view's columns 0-2 (x = -3..-1) and rows 0-1 (y = -2..-1) are outside; at (14, 14)
    # the columns 6-8 (x = 16..18) and rows 5-6 (y = 16..17) are
    cell = (1, 1) if corner == "top_left" else (14, 14)
    outside_cols, outside_rows = (range(0, 3), range(0, 2)) if corner == "top_left" else (range(6, 9), range(5, 7))
    _, obj = world[cell]
    if obj is not None:
        world.remove(obj)
    world[cell] = "grass"
    world.move(player, cell)
    obs, _, _, _, _ = env.step(A["noop"])
    view = obs["local_view"]
    inside = np.ones((HEIGHT, WIDTH), bool)
    inside[list(outside_rows), :] = False
    inside[:, list(outside_cols)] = False
    assert inside.sum() == 5 * 6
    assert not view[~inside].any()
    materials = view[..., : len(MATERIALS)].sum(axis=2)
    np.testing.assert_array_equal(materials[inside], 1)
    np.testing.assert_array_equal(view, expected_view(world, player.pos))


def test_inventory_facing_daylight_and_sleep():
    env = make_env()
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs["inventory"], inventory_vector(info))
    assert obs["inventory"][INVENTORY_KEYS.index("health")] == 9
    # step 0: 1 - |cos(0.3 pi)|^3 = 1 - 0.587785^3 = 0.796925
    assert obs["daylight"].dtype == np.float32 and obs["daylight"][0] == pytest.approx(0.796925, abs=1e-6)
    np.testing.assert_array_equal(obs["facing"], [0, 0, 0, 1])  # crafter's player starts facing down
    np.testing.assert_array_equal(obs["sleeping"], [0])
    # crafter turns the player even when the move is blocked
    for action, expected in (("move_left", [1, 0, 0, 0]), ("move_up", [0, 0, 1, 0]), ("move_right", [0, 1, 0, 0])):
        obs, _, _, _, info = env.step(A[action])
        np.testing.assert_array_equal(obs["facing"], expected)
        np.testing.assert_array_equal(obs["inventory"], inventory_vector(info))
        assert obs["daylight"][0] == np.float32(env.crafter_env._world.daylight)
    env.crafter_env._player.inventory["energy"] = 2
    obs, _, _, _, info = env.step(A["sleep"])
    assert info["sleeping"] is True
    np.testing.assert_array_equal(obs["sleeping"], [1])


def test_reset_with_the_same_seed_gives_the_same_observation():
    env = make_env()
    first, _ = env.reset(seed=5)
    env.step(A["move_left"])
    env.reset(seed=6)
    again, _ = env.reset(seed=5)
    assert set(first) == set(again)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key], err_msg=key)


def _first_divergence(
    pixel: CrafterEnv, symbolic: CrafterSymbolicEnv, actions: np.ndarray, seed: int, check_views: bool
) -> Tuple[Optional[int], int, int]:
    """
    Play the same actions in both envs (a new world, the same in both, after each death) and compare them step by
    step; returns the first step at which they differ (None: never), the number of night steps and of frames compared.
    """
    obs_p, info_p = pixel.reset(seed=seed)
    obs_s, info_s = symbolic.reset(seed=seed)
    night_steps = frames = 0
    for t, action in enumerate(actions):
        obs_p, rew_p, term_p, trunc_p, info_p = pixel.step(action)
        obs_s, rew_s, term_s, trunc_s, info_s = symbolic.step(action)
        same = (
            (rew_p, term_p, trunc_p) == (rew_s, term_s, trunc_s)
            and info_p["inventory"] == info_s["inventory"]
            and info_p["achievements"] == info_s["achievements"]
            and info_p["health_lost"] == info_s["health_lost"]
            and np.array_equal(info_p["player_pos"], info_s["player_pos"])
            and np.array_equal(info_p["semantic"], info_s["semantic"])
            and np.array_equal(obs_p["inventory"], obs_s["inventory"])
        )
        if not same:
            return t, night_steps, frames
        world = symbolic.crafter_env._world
        night = world.daylight < 0.5
        night_steps += int(night)
        if check_views:
            np.testing.assert_array_equal(obs_s["inventory"], inventory_vector(info_s))
            np.testing.assert_array_equal(obs_s["local_view"], expected_view(world, info_s["player_pos"]), f"step {t}")
            assert obs_s["daylight"][0] == np.float32(world.daylight)
            # the frame drawn on demand is the one the pixel env observed, night-time noise included
            if night or t % 20 == 0:
                np.testing.assert_array_equal(symbolic.render(), obs_p["pov"], f"step {t}")
                frames += 1
        if term_p:
            obs_p, _ = pixel.reset(seed=seed + t)
            obs_s, _ = symbolic.reset(seed=seed + t)
    return None, night_steps, frames


@pytest.mark.slow
def test_same_dynamics_as_the_pixel_env_through_the_night():
    # 400 steps of noop, moves and do: the first night (daylight < 0.5 from step 148 to 272 of an episode) has
    # zombies spawning and creatures moving, all drawn from the world's RNG that the night frames also draw from
    actions = np.random.default_rng(3).choice(
        [A[a] for a in ("noop", "move_left", "move_right", "move_up", "move_down", "do")], 400
    )
    pixel = CrafterEnv(area=TRAJECTORY_AREA)
    symbolic = CrafterSymbolicEnv(area=TRAJECTORY_AREA, render_mode="rgb_array")
    diverged, night_steps, frames = _first_divergence(pixel, symbolic, actions, seed=3, check_views=True)
    assert diverged is None
    assert night_steps >= 50 and frames >= 50  # the comparison did cover nights

    # the same run with the night noise draws left out goes wrong right after the first night frame (step 147)
    careless = CrafterSymbolicEnv(area=TRAJECTORY_AREA)
    careless.crafter_env._obs = lambda: None
    diverged, _, _ = _first_divergence(pixel, careless, actions, seed=3, check_views=False)
    assert diverged is not None and 147 <= diverged < 250


def test_render_draws_on_demand_without_touching_the_dynamics():
    assert make_env().render() is None  # no render_mode
    env = make_env(render_mode="rgb_array", render_size=(96, 96))
    assert env.render() is None  # before the first reset
    env.reset(seed=0)
    state = env.crafter_env._world.random.get_state()
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8 and frame.flags["C_CONTIGUOUS"]
    after = env.crafter_env._world.random.get_state()
    np.testing.assert_array_equal(state[1], after[1])
    assert state[2:] == after[2:]


def test_registered_ids_and_check_env():
    from stable_baselines3.common.env_checker import check_env

    for env_id in SYMBOLIC_IDS:
        assert env_id in CRAFTER_ENV_IDS and gym.spec(env_id).max_episode_steps == 10_000
    assert CRAFTER_ENV_IDS["sb3_forger/CrafterSymbolicObtainDiamond-v0"] == {
        "reward": "obtain_diamond",
        "terminate_on_diamond": True,
    }
    assert CRAFTER_ENV_IDS["sb3_forger/CrafterSymbolic-v0"] == {"reward": "crafter", "terminate_on_diamond": False}
    env = gym.make("sb3_forger/CrafterSymbolicObtainDiamond-v0")
    assert isinstance(env.unwrapped, CrafterSymbolicEnv)
    assert env.unwrapped.reward_mode == "obtain_diamond" and env.unwrapped.terminate_on_diamond
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # SB3's checker takes every 3-D Box for an image (dtype, bounds, 36x36 minimum): local_view is a grid of one-hots
    # that MultiInputPolicy flattens, so those three are expected; nothing else may be reported
    messages = [str(warning.message) for warning in caught]
    assert len(messages) == 3, messages
    assert all("local_view is an image" in m or "minimal resolution for an image" in m for m in messages), messages
    plain = gym.make("sb3_forger/CrafterSymbolic-v0", area=SMALL_AREA, render_mode="rgb_array").unwrapped
    assert plain.reward_mode == "crafter" and not plain.terminate_on_diamond
    # gymnasium's own checker, render modes and seeding included, has nothing to say
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium_check_env(plain)


def test_expert_acts_the_same_on_both_observations():
    from sb3_forger.experts.crafter import CrafterExpert

    runs: List[List[int]] = []
    for env_id in ("sb3_forger/CrafterObtainDiamond-v0", "sb3_forger/CrafterSymbolicObtainDiamond-v0"):
        env = gym.make(env_id, area=TRAJECTORY_AREA, max_episode_steps=120)
        expert = CrafterExpert(env, seed=0)
        obs, _ = env.reset(seed=4)
        actions, done, achievements = [], False, {}
        while not done:
            actions.append(expert(obs))
            obs, _, terminated, truncated, info = env.step(actions[-1])
            done, achievements = terminated or truncated, info["achievements"]
        runs.append(actions)
        assert achievements["collect_wood"] > 0  # the expert did play, not just stand
    assert len(runs[0]) == 120 and runs[0] == runs[1]


def test_tiny_symbolic_recording(tmp_path, monkeypatch, capsys):
    from sb3_forger.datasets.cli import main
    from sb3_forger.datasets.presets import ENV_PRESETS, resolve_env
    from sb3_forger.datasets.storage import read_metadata
    from sb3_forger.demonstrations import load_demonstrations

    env_id = "sb3_forger/CrafterSymbolicObtainDiamond-v0"
    pixel_preset = ENV_PRESETS["CrafterObtainDiamond"]
    for name in (env_id, "CrafterSymbolicObtainDiamond-v0"):
        resolved, kwargs, preset = resolve_env(name)
        assert resolved == env_id and kwargs == {"max_episode_steps": 3000}
        assert preset is ENV_PRESETS["CrafterSymbolicObtainDiamond"]
        assert (preset.bands, preset.info_keys, preset.expert) == (
            pixel_preset.bands,
            pixel_preset.info_keys,
            pixel_preset.expert,
        )
    # crafter's own reward has no bands, as with pixels
    assert resolve_env("sb3_forger/CrafterSymbolic-v0") == ("sb3_forger/CrafterSymbolic-v0", {}, None)

    preset = ENV_PRESETS["CrafterSymbolicObtainDiamond"]
    monkeypatch.setitem(ENV_PRESETS, preset.name, dataclasses.replace(preset, env_kwargs={"max_episode_steps": 40}))
    out = tmp_path / "symbolic"
    argv = ["collect-demos", "--env", env_id, "--return-range", "0", "799", "--episodes", "1", "--out", str(out)]
    assert main(argv + ["--no-progress"]) == 0
    assert "wrote 1 episodes" in capsys.readouterr().out
    path = str(out) + ".npz"
    meta = read_metadata(path)
    assert meta["env_id"] == env_id and meta["storage"] == "npz" and meta["env_kwargs"] == {"max_episode_steps": 40}
    (episode,) = load_demonstrations(path)
    n = len(episode)
    assert n == 40 or episode.terminated
    shapes = {key: value.shape for key, value in episode.obs.items()}
    assert shapes == {
        "local_view": (n + 1, 7, 9, 18),
        "inventory": (n + 1, 16),
        "facing": (n + 1, 4),
        "daylight": (n + 1, 1),
        "sleeping": (n + 1, 1),
    }
    np.testing.assert_array_equal(episode.obs["local_view"].sum(axis=(1, 2, 3)) > 0, True)
    np.testing.assert_array_equal(episode.obs["inventory"][1:], [inventory_vector(info) for info in episode.infos])


def test_dqn_multi_input_policy_flattens_the_local_view():
    from stable_baselines3 import DQN

    env = gym.make("sb3_forger/CrafterSymbolicObtainDiamond-v0", area=SMALL_AREA, max_episode_steps=60)
    model = DQN("MultiInputPolicy", env, buffer_size=200, learning_starts=60, batch_size=8, seed=0, device="cpu")
    model.learn(100)
    # float32, so not an image to SB3: stored as it is (no transpose) and flattened by the extractor
    assert model.replay_buffer.observations["local_view"].shape[1:] == (1, 7, 9, 18)
    assert model.policy.q_net.features_extractor.features_dim == 7 * 9 * 18 + 16 + 4 + 1 + 1
    assert model.replay_buffer.timeouts[: model.replay_buffer.pos].any()
