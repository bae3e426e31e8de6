"""Tests for the scripted Crafter demonstrator (:mod:`sb3_forger.experts.crafter`)."""

from typing import Any, List, Sequence, Tuple

import pytest

crafter = pytest.importorskip("crafter")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sb3_forger  # noqa: E402, F401  (registers the Crafter ids)
from sb3_forger.envs.crafter import ACTION_NAMES, CrafterEnv  # noqa: E402
from sb3_forger.experts.crafter import DIRECTIONS, MOVE_ACTIONS, CrafterExpert, plan_path  # noqa: E402
from sb3_forger.experts.noise import NoisyExpert  # noqa: E402

A = {name: i for i, name in enumerate(ACTION_NAMES)}
LEFT, RIGHT, UP, DOWN = range(4)  # indices into DIRECTIONS / MOVE_ACTIONS


# ----------------------------------------------------------------------------------------------------------------
# plan_path on hand-made cost grids
# ----------------------------------------------------------------------------------------------------------------


def grid(rows: Sequence[str]) -> Tuple[np.ndarray, dict]:
    """Cost grid (indexed [x, y]) from text rows: '.' costs 1, '#' 3, '~' and 'L' are impassable; letters found."""
    height, width = len(rows), len(rows[0])
    cost = np.ones((width, height))
    marks = {}
    for y, row in enumerate(rows):
        for x, ch in enumerate(row):
            if ch in "~L":
                cost[x, y] = np.inf
            elif ch == "#":
                cost[x, y] = 3.0
            elif ch not in ".":
                marks[ch] = (x, y)
    return cost, marks


def goal_at(cost: np.ndarray, cell: Tuple[int, int]) -> np.ndarray:
    """A goal mask of the grid's shape that holds one cell."""
    goal = np.zeros(cost.shape, bool)
    goal[cell] = True
    return goal


def assert_connected(path: List[Tuple[int, int]]) -> None:
    for a, b in zip(path, path[1:]):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1


def test_plan_path_goes_around_water():
    cost, marks = grid(
        [
            "S..~...",
            "...~...",
            "...~..G",
            ".......",
        ]
    )
    goal = goal_at(cost, marks["G"])
    path = plan_path(cost, marks["S"], goal, adjacent=False)
    assert path is not None and path[0] == marks["S"] and path[-1] == marks["G"]
    assert_connected(path)
    assert all(np.isfinite(cost[c]) for c in path)
    assert len(path) - 1 == 10  # around the bottom of the water: 3 down, 6 right, 1 up
    # nothing reachable: None
    cost[:, 3] = np.inf
    assert plan_path(cost, marks["S"], goal, adjacent=False) is None


def test_plan_path_never_enters_lava_and_prefers_walking_to_mining():
    cost, marks = grid(
        [
            "S##...",
            ".##LL.",
            ".##.G.",
            "......",
        ]
    )
    goal = goal_at(cost, marks["G"])
    path = plan_path(cost, marks["S"], goal, adjacent=False)
    assert path is not None and path[-1] == marks["G"]
    assert_connected(path)
    assert all(np.isfinite(cost[c]) for c in path)
    # walking down and around (8 steps) is cheaper than mining through the rock (2 cells at 3 each, then 2 steps)
    assert all(cost[c] == 1.0 for c in path[1:])
    assert len(path) - 1 == 8


def test_plan_path_adjacent_goals_end_on_the_target():
    # A target to face (a tree) is entered at cost 1 whatever its own cost, and the route ends on it.
    cost, marks = grid(["S..~G"])
    cost[marks["G"]] = np.inf
    goal = goal_at(cost, marks["G"])
    assert plan_path(cost, marks["S"], goal, adjacent=True) is None  # the water is in the way
    cost2, marks2 = grid(["S..G~"])
    cost2[marks2["G"]] = np.inf
    goal2 = goal_at(cost2, marks2["G"])
    path = plan_path(cost2, marks2["S"], goal2, adjacent=True)
    assert path == [(0, 0), (1, 0), (2, 0), (3, 0)]
    # already next to it: a two-cell route (face it, then act)
    assert plan_path(cost2, (2, 0), goal2, adjacent=True) == [(2, 0), (3, 0)]


def test_plan_path_direction_goals():
    # Goal: stand on X facing right. Starting on X facing right is already there; facing down is not.
    cost, marks = grid(["X..", "..."])
    goal = np.zeros((4,) + cost.shape, bool)
    goal[RIGHT][marks["X"]] = True
    assert plan_path(cost, marks["X"], goal, adjacent=False, start_dir=RIGHT) == [marks["X"]]
    path = plan_path(cost, marks["X"], goal, adjacent=False, start_dir=DOWN)
    assert path is None  # X can only be entered from its right (moving left) or from below (moving up)
    goal[UP][marks["X"]] = True
    assert plan_path(cost, marks["X"], goal, adjacent=False, start_dir=DOWN) == [(0, 0), (0, 1), (0, 0)]
    with pytest.raises(ValueError, match="adjacent"):
        plan_path(cost, (0, 0), goal, adjacent=True)


# ----------------------------------------------------------------------------------------------------------------
# The expert in hand-made worlds
# ----------------------------------------------------------------------------------------------------------------


def blank_world(area: Tuple[int, int] = (16, 16), floor: str = "sand") -> Tuple[CrafterEnv, Any, Any]:
    """A seeded env whose world is wiped to ``floor`` with no creatures (sand: nothing spawns on it)."""
    env = CrafterEnv(area=area)
    env.reset(seed=0)
    world, player = env.crafter_env._world, env.crafter_env._player
    for obj in world.objects:
        if obj is not player:
            world.remove(obj)
    world._mat_map[:] = world._mat_ids[floor]
    return env, world, player


def run(env: CrafterEnv, expert: Any, n_steps: int, until: Any = None) -> List[Tuple[int, Tuple[int, int]]]:
    """Step ``n_steps`` (or until ``until(info)``); return (action, player position after it) per step."""
    history = []
    obs = None
    for _ in range(n_steps):
        action = expert(obs)
        obs, _, terminated, _, info = env.step(action)
        history.append((action, tuple(int(v) for v in env.crafter_env._player.pos)))
        if terminated or (until is not None and until(info)):
            break
    return history


def test_expert_turns_to_face_a_blocked_cell_then_uses_it():
    env, world, player = blank_world()
    x, y = player.pos
    world[(x - 1, y)] = "tree"
    player.facing = (0, 1)
    expert = CrafterExpert(env, seed=0)
    # Facing down, tree on the left: move_left only turns (the tree blocks), then do cuts it.
    assert expert(None) == MOVE_ACTIONS[LEFT]
    env.step(MOVE_ACTIONS[LEFT])
    assert tuple(player.pos) == (x, y) and tuple(player.facing) == DIRECTIONS[LEFT]
    assert expert(None) == A["do"]
    env.step(A["do"])
    assert player.inventory["wood"] == 1


def test_expert_walks_around_lava_keeping_off_its_border():
    env, world, player = blank_world()
    x, y = (int(v) for v in player.pos)
    # A lava wall between the player and the only tree, open on the right only.
    for lx in range(0, 12):
        world[(lx, y - 3)] = "lava"
    world[(x, y - 6)] = "tree"
    lava = world._mat_map == world._mat_ids["lava"]
    border = lava.copy()
    for dx, dy in DIRECTIONS:
        border |= np.roll(lava, (dx, dy), axis=(0, 1))
    history = run(env, CrafterExpert(env, seed=0), 60, until=lambda info: info["inventory"]["wood"] > 0)
    assert player.inventory["wood"] == 1 and player.health > 0
    assert not any(border[pos] for _, pos in history)


def test_expert_drinks_when_thirsty():
    env, world, player = blank_world()
    x, y = (int(v) for v in player.pos)
    world[(x + 3, y)] = "water"
    world[(x - 2, y)] = "tree"  # nearer, but drinking comes first
    player.inventory["drink"] = 2
    history = run(env, CrafterExpert(env, seed=0), 12, until=lambda info: info["inventory"]["drink"] >= 5)
    assert player.inventory["drink"] >= 5
    assert player.inventory["wood"] == 0
    assert A["do"] in [a for a, _ in history]


def test_expert_fights_an_adjacent_zombie():
    env, world, player = blank_world()
    x, y = (int(v) for v in player.pos)
    player.facing = (0, 1)
    zombie = crafter.objects.Zombie(world, (x + 1, y), player)
    world.add(zombie)
    expert = CrafterExpert(env, seed=0)
    assert expert(None) == MOVE_ACTIONS[RIGHT]  # turn to it (it blocks the move)
    env.step(MOVE_ACTIONS[RIGHT])
    assert expert(None) == A["do"]


def test_expert_rejects_other_envs():
    with pytest.raises(TypeError, match="Crafter"):
        CrafterExpert(gym.make("CartPole-v1"))


# ----------------------------------------------------------------------------------------------------------------
# The expert in generated worlds
# ----------------------------------------------------------------------------------------------------------------


def _small_run(seed: int, noise: float, n_steps: int, until: str = "") -> Tuple[List[int], dict]:
    """Play a 32x32 world (4x faster to generate than the registered 64x64 one) with the expert, optionally noisy."""
    env = CrafterEnv(area=(32, 32), reward="obtain_diamond")
    expert = CrafterExpert(env, seed=seed)
    policy = NoisyExpert(expert, env.action_space, mode="epsilon", level=noise, seed=seed) if noise else expert
    obs, info = env.reset(seed=seed)
    actions = []
    for _ in range(n_steps):
        action = policy(obs)
        assert isinstance(action, int) and 0 <= action < len(ACTION_NAMES)
        actions.append(action)
        obs, _, terminated, _, info = env.step(action)
        if terminated or (until and info["achievements"][until] > 0):
            break
    return actions, info


@pytest.fixture(scope="module")
def tech_tree_run() -> Tuple[List[int], dict]:
    # Seed 3 (crafter 1.8.3): wood at step 5, table 31, wood pickaxe 32, stone pickaxe 37; 150 steps leave a margin.
    return _small_run(seed=3, noise=0.0, n_steps=150, until="make_stone_pickaxe")


def test_expert_climbs_the_first_tiers_of_the_tech_tree(tech_tree_run):
    actions, info = tech_tree_run
    achievements = info["achievements"]
    for name in ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone", "make_stone_pickaxe"):
        assert achievements[name] > 0, name
    assert info["inventory"]["wood_pickaxe"] == 1 and info["inventory"]["stone_pickaxe"] == 1
    assert info["inventory"]["health"] > 0


def test_expert_is_deterministic_for_a_seed(tech_tree_run):
    actions, _ = tech_tree_run
    again, _ = _small_run(seed=3, noise=0.0, n_steps=30)
    assert again == actions[:30]


def test_expert_replans_under_epsilon_noise():
    # A quarter of the actions random: the expert never relies on its last action having happened, so it still
    # collects wood and places a table (measured: wood at step 8, table at 38).
    actions, info = _small_run(seed=1, noise=0.25, n_steps=150, until="place_table")
    assert info["achievements"]["collect_wood"] > 0 and info["achievements"]["place_table"] > 0


def test_expert_measurement_matches_a_hand_played_episode(capsys):
    from harness.crafter.expert_evaluation import evaluate_crafter_expert

    result = evaluate_crafter_expert(2, seed=3, max_episode_steps=40, verbose=True)
    # the same two worlds played step by step: the expert alone is deterministic for a world
    env = gym.make("sb3_forger/CrafterObtainDiamond-v0", max_episode_steps=40)
    expert = CrafterExpert(env, seed=3)
    for episode, world in zip(result["episodes"], (3, 4), strict=True):
        obs, _ = env.reset(seed=world)
        first_step, total, lost = {}, 0.0, {}
        for step in range(1, 41):
            obs, reward, terminated, truncated, info = env.step(expert(obs))
            total += float(reward)
            lost = {k: lost.get(k, 0) + int(v) for k, v in info["health_lost"].items()}
            first_step.update({k: step for k, v in info["achievements"].items() if v > 0 and k not in first_step})
            if terminated or truncated:
                break
        assert (episode["seed"], episode["length"], episode["return"]) == (world, step, total)
        assert episode["first_step"] == {k: v for k, v in first_step.items() if k in result["success"]}
        assert episode["died"] is False and episode["death_cause"] is None and episode["health_lost"] == lost
    env.close()
    assert result["success"] == {k: sum(k in e["first_step"] for e in result["episodes"]) for k in result["success"]}
    assert result["success"]["collect_wood"] >= 1  # 40 steps are enough to fell a tree
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed] == ["episode 0 (seed 3)", "episode 1 (seed 4)"]
