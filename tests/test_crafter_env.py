"""Tests for the Crafter environment wrapper (:mod:`sb3_forger.envs.crafter`)."""

import sys
from typing import Any, Dict, Tuple

import pytest

crafter = pytest.importorskip("crafter")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from sb3_forger.envs.crafter import (  # noqa: E402
    ACTION_NAMES,
    CRAFTER_ENV_IDS,
    CRAFTER_MAX_EPISODE_STEPS,
    HEALTH_LOSS_CAUSES,
    INVENTORY_KEYS,
    NIGHT_DAYLIGHT,
    OBTAIN_DIAMOND_REWARDS,
    CrafterEnv,
    daylight_at_step,
)
from sb3_forger.registration import register_envs  # noqa: E402

# World generation (pure-Python simplex noise over every cell) dominates the cost of a reset, ~1 s on crafter's 64x64
# world and gymnasium's check_env resets a dozen times: the tests use small worlds, which crafter handles the same
# way (the player starts in the middle). The trajectory test uses a larger one, with room for creatures to spawn.
SMALL_AREA = (16, 16)
TRAJECTORY_AREA = (32, 32)
A = {name: i for i, name in enumerate(ACTION_NAMES)}


def make_env(**kwargs: Any) -> CrafterEnv:
    return CrafterEnv(**{"area": SMALL_AREA, **kwargs})


def inventory_vector(info: Dict[str, Any]) -> np.ndarray:
    return np.array([info["inventory"][k] for k in INVENTORY_KEYS], dtype=np.float32)


def face(env: CrafterEnv, material: str) -> Tuple[int, int]:
    """Turn the cell the player faces into ``material`` (removing any creature there) and return it."""
    world, player = env.crafter_env._world, env.crafter_env._player
    target = (int(player.pos[0] + player.facing[0]), int(player.pos[1] + player.facing[1]))
    _, obj = world[target]
    if obj is not None:
        world.remove(obj)
    world[target] = material
    return target


def test_tables_match_crafter():
    assert tuple(crafter.constants.actions) == ACTION_NAMES
    assert len(ACTION_NAMES) == 17
    assert tuple(crafter.constants.items) == INVENTORY_KEYS
    assert set(OBTAIN_DIAMOND_REWARDS) <= set(crafter.constants.achievements)
    # doubling along the tech tree: never decreasing, diamond the largest
    values = list(OBTAIN_DIAMOND_REWARDS.values())
    assert values == sorted(values) and values[-1] == max(values) == OBTAIN_DIAMOND_REWARDS["collect_diamond"]


def test_check_env_and_spaces():
    register_envs()
    # through gym.make, so the env has a spec and check_env can also try the other render modes
    env = gym.make("sb3_forger/CrafterObtainDiamond-v0", area=SMALL_AREA, render_mode="rgb_array").unwrapped
    check_env(env)
    assert env.action_space == gym.spaces.Discrete(17)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    pov_space, inv_space = env.observation_space["pov"], env.observation_space["inventory"]
    assert pov_space.shape == (64, 64, 3) and pov_space.dtype == np.uint8
    assert inv_space.shape == (16,) and inv_space.dtype == np.float32
    assert np.all(inv_space.low == 0) and np.all(inv_space.high == 9)
    obs, info = env.reset(seed=0)
    assert obs["pov"].dtype == np.uint8 and obs["pov"].flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(env.render(), obs["pov"])
    np.testing.assert_array_equal(obs["inventory"], inventory_vector(info))
    assert info["inventory"]["health"] == 9 and info["inventory"]["wood"] == 0
    assert set(info["achievements"]) == set(crafter.constants.achievements)


def test_seeding_worlds_and_trajectories():
    env_a = make_env(area=TRAJECTORY_AREA)
    # b also renders every step at another size: rendering must not consume the world's RNG (crafter's night noise
    # draws from it), or b's creatures would diverge from a's
    env_b = make_env(area=TRAJECTORY_AREA, render_mode="rgb_array", render_size=(96, 96))
    obs_a, info_a = env_a.reset(seed=1)
    obs_b, info_b = env_b.reset(seed=1)
    first_pov = obs_a["pov"].copy()
    np.testing.assert_array_equal(obs_a["pov"], obs_b["pov"])
    np.testing.assert_array_equal(info_a["semantic"], info_b["semantic"])
    world_1 = info_a["semantic"].copy()

    # 200 steps cross crafter's creature balancing (every 10 steps, where plain-set iteration order used to make
    # same-seed worlds diverge) and the start of the first night (step ~150)
    actions = np.random.default_rng(0).choice([A["noop"], A["move_left"], A["move_right"], A["do"]], size=200)
    for t, action in enumerate(actions):
        obs_a, rew_a, term_a, trunc_a, info_a = env_a.step(action)
        obs_b, rew_b, term_b, trunc_b, info_b = env_b.step(action)
        assert env_b.render().shape == (96, 96, 3)
        np.testing.assert_array_equal(obs_a["pov"], obs_b["pov"], err_msg=f"step {t}")
        np.testing.assert_array_equal(obs_a["inventory"], obs_b["inventory"])
        np.testing.assert_array_equal(info_a["semantic"], info_b["semantic"], err_msg=f"step {t}")
        np.testing.assert_array_equal(obs_a["inventory"], inventory_vector(info_a))
        assert (rew_a, term_a, trunc_a) == (rew_b, term_b, trunc_b)
        if term_a:
            break

    _, info = env_a.reset(seed=2)
    world_2 = info["semantic"].copy()
    assert not np.array_equal(world_2, world_1)
    _, info = env_a.reset()  # no seed: the next world of the stream, a new one
    assert not np.array_equal(info["semantic"], world_2) and not np.array_equal(info["semantic"], world_1)
    # same seed after other episodes: the same world again (crafter itself would seed by its episode counter)
    obs, info = env_a.reset(seed=1)
    np.testing.assert_array_equal(obs["pov"], first_pov)
    np.testing.assert_array_equal(info["semantic"], world_1)


def test_obtain_diamond_pays_each_item_once():
    env = make_env(reward="obtain_diamond", terminate_on_diamond=True)
    env.reset(seed=0)
    player = env.crafter_env._player

    def step(action: str) -> Tuple[float, bool, Dict[str, Any]]:
        obs, reward, terminated, truncated, info = env.step(A[action])
        np.testing.assert_array_equal(obs["inventory"], inventory_vector(info))
        assert not truncated
        return reward, terminated, info

    face(env, "tree")
    reward, terminated, info = step("do")
    assert (reward, terminated) == (OBTAIN_DIAMOND_REWARDS["collect_wood"], False)
    assert info["inventory"]["wood"] == 1 and info["achievements"]["collect_wood"] == 1
    first_info_inventory = info["inventory"]
    face(env, "tree")
    reward, _, info = step("do")
    assert reward == 0.0 and info["inventory"]["wood"] == 2
    # info["inventory"] is a copy: later steps (and crafter's own dict) do not change it
    assert first_info_inventory["wood"] == 1
    player.inventory["wood"] = 5
    assert info["inventory"]["wood"] == 2

    face(env, "grass")
    reward, _, info = step("place_table")
    assert reward == OBTAIN_DIAMOND_REWARDS["place_table"] and info["inventory"]["wood"] == 3
    face(env, "grass")
    reward, _, info = step("place_table")
    assert reward == 0.0 and info["achievements"]["place_table"] == 2  # placed again, not paid again

    # the table just placed is the faced cell, so it is nearby
    reward, _, info = step("make_wood_pickaxe")
    assert reward == OBTAIN_DIAMOND_REWARDS["make_wood_pickaxe"] and info["inventory"]["wood_pickaxe"] == 1
    player.inventory["wood"] = 1
    reward, _, info = step("make_wood_pickaxe")
    assert reward == 0.0 and info["inventory"]["wood_pickaxe"] == 2

    player.inventory["iron_pickaxe"] = 1  # handed over, not made: the pickaxe reward is not paid
    face(env, "diamond")
    reward, terminated, info = step("do")
    assert reward == OBTAIN_DIAMOND_REWARDS["collect_diamond"] and terminated
    assert info["inventory"]["diamond"] == 1


@pytest.mark.parametrize("mode, expected", [("crafter", 1.0), ("none", 0.0)])
def test_crafter_and_none_rewards(mode: str, expected: float):
    env = make_env(reward=mode)
    env.reset(seed=0)
    face(env, "tree")
    _, reward, _, _, info = env.step(A["do"])
    assert reward == expected  # crafter: +1 for the first collect_wood unlock (health unchanged)
    assert info["reward"] == 1.0  # crafter's own reward, whatever the mode
    face(env, "tree")
    _, reward, _, _, _ = env.step(A["do"])
    assert reward == 0.0


def test_registration_death_and_time_limit():
    register_envs()
    register_envs()  # idempotent
    for env_id in CRAFTER_ENV_IDS:
        assert gym.spec(env_id).max_episode_steps == CRAFTER_MAX_EPISODE_STEPS == 10000

    env = gym.make("sb3_forger/CrafterObtainDiamond-v0", area=SMALL_AREA, max_episode_steps=5)
    assert env.unwrapped.reward_mode == "obtain_diamond" and env.unwrapped.terminate_on_diamond
    env.reset(seed=0)
    for _ in range(4):
        _, _, terminated, truncated, _ = env.step(A["noop"])
        assert not terminated and not truncated
    _, _, terminated, truncated, _ = env.step(A["noop"])
    assert truncated and not terminated  # the time limit is a truncation, never a termination

    env.reset(seed=0)
    env.unwrapped.crafter_env._player.health = 0
    _, _, terminated, truncated, info = env.step(A["noop"])
    assert terminated and not truncated and info["discount"] == 0.0 and info["inventory"]["health"] == 0


def quiet_world(env: CrafterEnv) -> Any:
    """Remove every creature but the player (new ones spawn at least 6 cells away, out of reach for a step)."""
    world, player = env.crafter_env._world, env.crafter_env._player
    for obj in list(world.objects):
        if obj is not player:
            world.remove(obj)
    return player


def shoot_at_player(env: CrafterEnv) -> None:
    """An arrow on the cell left of the player, flying right: crafter's arrows hit whatever is next, for 2 health."""
    world, player = env.crafter_env._world, env.crafter_env._player
    cell = (int(player.pos[0]) - 1, int(player.pos[1]))
    _, obj = world[cell]
    if obj is not None:
        world.remove(obj)
    world[cell] = "grass"
    world.add(crafter.objects.Arrow(world, np.array(cell), (1, 0)))


def test_health_lost_by_cause():
    env = make_env()
    _, info = env.reset(seed=0)
    assert info["sleeping"] is False
    player = quiet_world(env)
    _, _, _, _, info = env.step(A["noop"])
    assert info["health_lost"] == dict.fromkeys(HEALTH_LOSS_CAUSES, 0) and info["inventory"]["health"] == 9

    # An arrow hits: 2 points to "attack".
    shoot_at_player(env)
    _, _, _, _, info = env.step(A["noop"])
    assert info["inventory"]["health"] == 7
    assert info["health_lost"] == {"attack": 2, "attack_asleep": 0, "needs": 0, "lava": 0}

    # Drink at 0 with the recovery counter at -15: this step's needs tick takes 1 point.
    player.inventory["drink"], player._recover = 0, -15
    _, _, _, _, info = env.step(A["noop"])
    assert info["inventory"]["health"] == 6
    assert info["health_lost"] == {"attack": 0, "attack_asleep": 0, "needs": 1, "lava": 0}

    # A regained point and a hit in the same step: 6 + 1 - 2 = 5, and the hit is still counted as 2.
    player.inventory["drink"], player._recover = 9, 25
    shoot_at_player(env)
    _, _, _, _, info = env.step(A["noop"])
    assert info["inventory"]["health"] == 5
    assert info["health_lost"] == {"attack": 2, "attack_asleep": 0, "needs": 0, "lava": 0}

    # Hit while asleep: the same arrow, counted as "attack_asleep"; the player wakes at its next update.
    player.inventory["energy"] = 3
    env.step(A["noop"])  # crafter wakes a player hurt since its last update, so the last hit must be a step old
    _, _, _, _, info = env.step(A["sleep"])
    assert info["sleeping"] is True
    shoot_at_player(env)
    _, _, _, _, info = env.step(A["noop"])
    assert info["inventory"]["health"] == 3
    assert info["health_lost"] == {"attack": 0, "attack_asleep": 2, "needs": 0, "lava": 0}
    _, _, _, _, info = env.step(A["noop"])
    assert info["sleeping"] is False

    # Walking into lava takes what is left.
    player.facing = (0, 1)
    face(env, "lava")
    _, _, terminated, _, info = env.step(A["move_down"])
    assert terminated and info["inventory"]["health"] == 0
    assert info["health_lost"] == {"attack": 0, "attack_asleep": 0, "needs": 0, "lava": 3}


def test_missing_crafter_gives_install_hint(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setitem(sys.modules, "crafter", None)  # `import crafter` now raises ImportError
    register_envs()  # registering never imports crafter
    with pytest.raises(ImportError, match="pip install crafter"):
        gym.make("sb3_forger/Crafter-v0")


def test_dqn_multi_input_policy_learns():
    from stable_baselines3 import DQN

    register_envs()
    # short episodes so the 200 steps include time-limit truncations, which SB3 must see as timeouts
    env = gym.make("sb3_forger/CrafterObtainDiamond-v0", area=SMALL_AREA, max_episode_steps=90)
    model = DQN("MultiInputPolicy", env, buffer_size=300, learning_starts=100, batch_size=8, seed=0, device="cpu")
    model.learn(200)
    buffer = model.replay_buffer
    assert buffer.observations["pov"].shape[2:] == (3, 64, 64)  # SB3 transposed the image for its CNN
    assert buffer.timeouts[: buffer.pos].any()


def test_daylight_at_step_follows_crafters_clock():
    # by hand: 1 - |cos(pi * (step / 300 % 1 + 0.3))|^3 is 1 - cos(0.3 pi)^3 = 0.796925 at reset, 1 at step 60 (noon),
    # 0 at step 210 (midnight), and the cycle starts again at step 300
    assert daylight_at_step(np.array([0, 60, 210, 300, 510])) == pytest.approx([0.796925, 1.0, 0.0, 0.796925, 0.0], abs=1e-6)
    env = make_env()
    env.reset(seed=3)
    clock = env.crafter_env  # crafter's own clock, set to each step of two days (a player would not live them all)
    seen = []
    for step in range(600):
        clock._step = step
        clock._update_time()
        seen.append(clock._world.daylight)
    assert daylight_at_step(np.arange(600)) == pytest.approx(seen, abs=1e-12)
    assert [step for step in range(300) if daylight_at_step(step) < NIGHT_DAYLIGHT] == list(range(161, 260))
