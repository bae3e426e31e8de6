"""
A scripted demonstrator for Crafter (:mod:`sb3_forger.envs.crafter`) that climbs the tech tree from privileged state.

The learning agent sees the pixels and the inventory; :class:`CrafterExpert` reads the world itself (the material map,
the creatures, the player's position, facing and inventory) through ``env.unwrapped.crafter_env`` and plans on it:

- a goal is chosen from the inventory and the world every call (survival first, then the next tech-tree item);
- Dijkstra (:func:`plan_path`) over the 64x64 map finds the cheapest route to it: grass, sand and path are walked,
  trees are cut through, stone, coal, iron and diamond are mined through once the right pickaxe is held, water is
  bridged with a placed stone (then mined back), lava and (when there is another way) the cells beside it are never
  entered;
- the first step of the route becomes one action: a move, or a turn (moving into a blocked cell only turns the player)
  followed by ``do`` (mine, cut, drink, hit) or a ``place_*``.

Nothing is assumed about the previous action: the expert re-plans from the current state every call, so it can be
wrapped in :class:`sb3_forger.experts.noise.NoisyExpert`. Its per-item success rates are measured by the benchmark
harness (``evaluate_crafter_expert`` in ``benchmarks/harness/crafter/expert_evaluation.py``).
"""

import heapq
import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np

from sb3_forger.envs.crafter import ACTION_NAMES, DAY_LENGTH, NIGHT_DAYLIGHT, TECH_TREE

__all__ = ["CrafterExpert", "DIRECTIONS", "TECH_TREE", "plan_path"]

A: Dict[str, int] = {name: i for i, name in enumerate(ACTION_NAMES)}
"""Action name -> index."""

DIRECTIONS: Tuple[Tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
"""Crafter's unit moves in ``(x, y)`` cells, in the order of ``move_left``, ``move_right``, ``move_up``, ``move_down``."""

MOVE_ACTIONS: Tuple[int, ...] = (A["move_left"], A["move_right"], A["move_up"], A["move_down"])
"""``MOVE_ACTIONS[d]`` moves (or, into a blocked cell, turns) the player along ``DIRECTIONS[d]``."""


WALKABLE = ("grass", "sand", "path")
"""Materials creatures and the player walk on (the player also walks on lava, and dies)."""

MINED = {"tree": None, "stone": "wood_pickaxe", "coal": "wood_pickaxe", "iron": "stone_pickaxe", "diamond": "iron_pickaxe"}
"""Materials the expert cuts or mines through, and the tool that needs (they leave grass or path)."""

_INF = math.inf
_NEIGHBOURS_CACHE: Dict[Tuple[int, int], List[List[Tuple[int, int]]]] = {}


def _neighbours(shape: Tuple[int, int]) -> List[List[Tuple[int, int]]]:
    """``[(flat index of the neighbour, direction index), ...]`` of every flat cell ``x * H + y`` of a ``(W, H)`` grid."""
    if shape not in _NEIGHBOURS_CACHE:
        width, height = shape
        table = []
        for x in range(width):
            for y in range(height):
                cells = []
                for d, (dx, dy) in enumerate(DIRECTIONS):
                    if 0 <= x + dx < width and 0 <= y + dy < height:
                        cells.append(((x + dx) * height + y + dy, d))
                table.append(cells)
        _NEIGHBOURS_CACHE[shape] = table
    return _NEIGHBOURS_CACHE[shape]


def plan_path(
    cost: np.ndarray,
    start: Tuple[int, int],
    goal: np.ndarray,
    adjacent: bool = True,
    start_dir: Optional[int] = None,
    max_cost: float = _INF,
) -> Optional[List[Tuple[int, int]]]:
    """
    Cheapest 4-connected route on a grid (Dijkstra), from ``start`` to the nearest goal.

    Grids are indexed ``[x, y]`` like crafter's material map.

    :param cost: ``(W, H)`` cost of *entering* each cell; ``np.inf`` where it cannot be entered. The start's own
        cost is ignored.
    :param start: ``(x, y)`` of the start.
    :param goal: ``(W, H)`` bool mask of the goal cells, or, with ``adjacent=False``, optionally ``(4, W, H)``:
        ``goal[d, x, y]`` says that ``(x, y)`` is a goal when entered moving along ``DIRECTIONS[d]`` (so facing that
        way), which is how the expert finds a cell from which it faces a free one to place something on.
    :param adjacent: ``True``: the goals are cells to *face* (a tree to cut, water to drink, a cow to hit): each is
        entered at cost 1 whatever its own cost, ends the route and is never passed through, so the route's last cell
        is the goal and the one before it is where the player stands. ``False``: the goals are cells to stand on,
        entered at their own cost; the start counts when it is a goal (a one-cell route).
    :param start_dir: The direction index the player faces at the start (for direction-dependent goals).
    :param max_cost: Give up beyond this route cost.
    :return: The cells of the route from ``start`` to the goal, both included, or ``None`` if no goal is reachable.
    """
    return _plan(cost, start, goal, adjacent, start_dir, max_cost)[0]


def _plan(
    cost: np.ndarray,
    start: Tuple[int, int],
    goal: np.ndarray,
    adjacent: bool = True,
    start_dir: Optional[int] = None,
    max_cost: float = _INF,
) -> Tuple[Optional[List[Tuple[int, int]]], float]:
    """:func:`plan_path` and the route's cost (``inf`` when there is none)."""
    width, height = cost.shape
    goal = np.asarray(goal, dtype=bool)
    if goal.shape not in ((width, height), (4, width, height)):
        raise ValueError(f"goal must have shape {(width, height)} or {(4, width, height)}, got {goal.shape}")
    if goal.ndim == 3 and adjacent:
        raise ValueError("direction-dependent goals are cells to stand on: use adjacent=False")
    if not goal.any():
        return None, _INF
    # Pure-Python Dijkstra on flat lists: a search usually stops after a few hundred cells, where numpy's per-call
    # overhead would dominate; the worst case (nothing reachable) is 4096 cells, a few milliseconds. With
    # direction-dependent goals a state is (cell, direction of arrival), so a route may also come back to its start.
    cost_list = cost.ravel().tolist()
    directional = goal.ndim == 3
    k = 4 if directional else 1
    if directional:
        goal_dirs = [row.ravel().tolist() for row in goal]
        goal_any = goal.any(axis=0).ravel().tolist()
    else:
        goal_any = goal.ravel().tolist()
    neighbours = _neighbours((width, height))
    source = int(start[0]) * height + int(start[1])
    if not adjacent and goal_any[source] and (not directional or start_dir is None or goal_dirs[int(start_dir)][source]):
        return [(int(start[0]), int(start[1]))], 0.0
    first = source * k + (int(start_dir) if directional and start_dir is not None else 0)
    dist = [_INF] * (width * height * k)
    parent = [-1] * (width * height * k)
    dist[first] = 0.0
    heap: List[Tuple[float, int]] = [(0.0, first)]
    found = -1
    while heap:
        d, state = heapq.heappop(heap)
        if d > dist[state]:
            continue
        u = state // k
        if state != first and goal_any[u] and (adjacent or not directional or goal_dirs[state % k][u]):
            found = state
            break
        for v, dv in neighbours[u]:
            if adjacent and goal_any[v]:
                nd = d + 1.0
            else:
                c = cost_list[v]
                if c == _INF:
                    continue
                nd = d + c
            nxt = v * k + (dv if directional else 0)
            if nd < dist[nxt] and nd <= max_cost:
                dist[nxt] = nd
                parent[nxt] = state
                heapq.heappush(heap, (nd, nxt))
    if found < 0:
        return None, _INF
    path = []
    state = found
    while state >= 0:
        u = state // k
        path.append((u // height, u % height))
        state = parent[state]
    return path[::-1], dist[found]


def _shift(mask: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """``out[x, y] = mask[x + dx, y + dy]`` (``False`` outside the grid)."""
    out = np.zeros_like(mask)
    width, height = mask.shape
    out[max(0, -dx) : width - max(0, dx), max(0, -dy) : height - max(0, dy)] = mask[
        max(0, dx) : width + min(0, dx), max(0, dy) : height + min(0, dy)
    ]
    return out


def _dilate4(mask: np.ndarray) -> np.ndarray:
    """The cells of ``mask`` and their 4 neighbours."""
    out = mask.copy()
    for dx, dy in DIRECTIONS:
        out |= _shift(mask, dx, dy)
    return out


def _dilate8(mask: np.ndarray, radius: int = 1) -> np.ndarray:
    """The cells within Chebyshev distance ``radius`` of ``mask`` (crafter's ``nearby`` square for radius 1)."""
    # separable: a square is a row of width 2r+1 swept along a column of height 2r+1
    rows = mask.copy()
    for d in range(1, radius + 1):
        rows |= _shift(mask, d, 0) | _shift(mask, -d, 0)
    out = rows.copy()
    for d in range(1, radius + 1):
        out |= _shift(rows, 0, d) | _shift(rows, 0, -d)
    return out


def _field(cost: np.ndarray, start: Tuple[int, int], max_cost: float) -> Tuple[np.ndarray, List[int]]:
    """
    Dijkstra from ``start`` to every cell within ``max_cost`` (cost of entering each cell, as in :func:`plan_path`).

    :return: The route cost to each cell (``inf`` beyond ``max_cost``) and the parent of each flat cell ``x * H + y``.
    """
    width, height = cost.shape
    cost_list = cost.ravel().tolist()
    neighbours = _neighbours((width, height))
    source = int(start[0]) * height + int(start[1])
    dist = [_INF] * (width * height)
    parent = [-1] * (width * height)
    dist[source] = 0.0
    heap: List[Tuple[float, int]] = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, _ in neighbours[u]:
            nd = d + cost_list[v]
            if nd < dist[v] and nd <= max_cost:
                dist[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd, v))
    return np.array(dist).reshape(width, height), parent


def _route(parent: List[int], height: int, cell: Tuple[int, int]) -> List[Tuple[int, int]]:
    """The route to ``cell`` from the parents of :func:`_field`."""
    path = []
    u = cell[0] * height + cell[1]
    while u >= 0:
        path.append((u // height, u % height))
        u = parent[u]
    return path[::-1]


def _count4(mask: np.ndarray) -> np.ndarray:
    """Number of 4-neighbours of each cell in ``mask``."""
    return sum(_shift(mask, dx, dy).astype(np.int8) for dx, dy in DIRECTIONS)  # type: ignore[return-value]


class CrafterExpert:
    """
    A goal-driven Crafter player that reads the world (privileged state) and climbs the tech tree:
    wood -> table -> wood pickaxe (and sword) -> stone -> stone pickaxe (and sword) -> furnace -> coal and iron ->
    iron pickaxe -> diamond.

    Every call it re-reads the world and picks the first goal that applies, so a failed or replaced action (noise)
    is simply re-planned (the only memory kept between calls: a hysteresis on resting, when the player was last hurt
    or dodged, and an exploration target):

    1. asleep: ``noop`` (crafter ignores actions until the player wakes);
    2. danger: face and hit an adjacent zombie or skeleton; in a skeleton's (or a flying arrow's) line of fire, put a
       stone in front if the shooter is there, else step out of the line;
    3. survival: drink from adjacent water while drink is below the maximum, eat an adjacent cow while food is at most
       ``food_top_up``; fetch water or a cow a few steps away once drink or food is at most 6 (farther at dusk), from
       anywhere once it is at most ``drink_low`` / ``food_low`` (only near ones at night or with little health,
       unless it is gone); with health at most ``health_low``, rest in a shelter until it is 4 higher; with energy at
       most ``energy_low``, sleep in a shelter; while it is dark (``night_shelter``), wait in a shelter, asleep while
       energy is not full, unless the next tech-tree target is a few steps away. A shelter is a dead end or a pocket
       dug into the rock, as far from the grass as one is near (zombies spawn there and chase from 8 cells) and out of
       the skeletons' reach; the cell in front is closed with a stone;
    4. the tech tree: collect wood (enough for the table, the wood, stone and iron pickaxes, the swords and a second
       table, at most 9), walk to the edge of the nearest rock and place the table there, make the wood pickaxe,
       mine stone, make the stone pickaxe, place the furnace beside the table, mine coal and iron (tunnelling through
       rock), make the iron pickaxe at a table-and-furnace spot (a new table and furnace where the iron is when the old
       ones are far and the wood and stone allow), then mine the nearest diamond; swords are made when the spare
       resources allow and the player stands at a table;
    5. otherwise (nothing left, or nothing reachable): wait in a shelter, or walk to random reachable cells by day.

    Routes come from :func:`plan_path`: grass, sand and path cost 1 per step, trees 3 (cut, then walk), stone and ores
    3 once the pickaxe is held (mine, then walk), water 5 when a stone and a pickaxe are held (place a stone, mine it,
    walk); creatures make a cell dearer; lava is never entered, and the cells beside lava only when no route avoids
    them (a random action there could step into it). The ``make`` and ``place`` rules (costs, required tools and
    ``nearby`` stations, crafter checks the 3x3 square around the player) are read from ``crafter.constants``.

    Measured with the benchmark harness's ``evaluate_crafter_expert`` (``benchmarks/harness/crafter/``) on
    ``sb3_forger/CrafterObtainDiamond-v0`` (crafter 1.8.3), worlds of ``reset(seed=s)`` for ``s = 0..29``, limit 3000
    steps: wood, table, wood pickaxe, stone, coal, stone pickaxe and iron in 30/30 episodes, furnace 29/30, iron
    pickaxe 28/30, diamond 26/30 (seed 2's world has none); 4 deaths; 313.5 steps per episode on average (median ~190;
    the episode ends with the diamond). With :class:`sb3_forger.experts.noise.NoisyExpert` ``"epsilon"`` noise 0.1
    (seeds 0..9): iron pickaxe 9/10, diamond 7/10, 541 steps on average.

    :param env: The Crafter environment (:class:`sb3_forger.envs.crafter.CrafterEnv`, wrapped or not) whose world it reads.
    :param seed: Seed of the numpy Generator used for exploration targets (the expert is deterministic given it).
    :param make_swords: Whether to make the wood and stone swords (they halve the hits a zombie takes).
    :param drink_low: Walk to water when drink is at most this.
    :param food_low: Hunt a cow when food is at most this.
    :param food_top_up: Hit an adjacent cow when food is at most this.
    :param energy_low: Sleep when energy is at most this.
    :param health_low: Rest in a shelter from this health until it is 4 higher.
    :param night_shelter: Wait in a shelter (asleep while energy is not full) while the daylight is below ``dark``.
    :param dark: Daylight level (crafter's ``world.daylight``, 0 to 1) below which it is night.
    :param near_cost: Route cost under which an existing table (or table and furnace) is walked to rather than a new one
        placed.
    :param verbose: Print each new goal.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: Optional[int] = None,
        make_swords: bool = True,
        drink_low: int = 4,
        food_low: int = 4,
        food_top_up: int = 6,
        energy_low: int = 2,
        health_low: int = 3,
        night_shelter: bool = True,
        dark: float = NIGHT_DAYLIGHT,
        near_cost: float = 12.0,
        verbose: bool = False,
    ) -> None:
        if not hasattr(env.unwrapped, "crafter_env"):
            raise TypeError(f"CrafterExpert needs a sb3_forger Crafter environment (CrafterEnv), got {env}")
        import crafter

        self.env = env
        unwrapped: Any = env.unwrapped
        self._cenv: Any = unwrapped.crafter_env  # the crafter.Env: one per CrafterEnv, kept across resets
        self.rng = np.random.default_rng(seed)
        self.make_swords = bool(make_swords)
        self.drink_low = int(drink_low)
        self.food_low = int(food_low)
        self.food_top_up = int(food_top_up)
        self.energy_low = int(energy_low)
        self.health_low = int(health_low)
        self.night_shelter = bool(night_shelter)
        self.dark = float(dark)
        self.near_cost = float(near_cost)
        self.verbose = bool(verbose)
        self._constants = crafter.constants
        self.table_wood = int(crafter.constants.place["table"]["uses"].get("wood", 0))
        self.furnace_stone = int(crafter.constants.place["furnace"]["uses"].get("stone", 0))
        self._player: Any = None
        self._explore_target: Optional[Tuple[int, int]] = None
        self._recovering = False
        self._last_health = 0
        self._hurt_step = -(10**9)
        self._dodge_step = -(10**9)
        self._settled_at: Optional[Tuple[Tuple[int, int], int, bool]] = None
        self.goal = ""
        """Name of the goal behind the last action (diagnostics)."""

    def seed(self, seed: Optional[int] = None) -> None:
        """
        Re-seed the Generator that draws the exploration targets.

        :param seed: The new seed.
        """
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------------------------------------------------
    # World state
    # ------------------------------------------------------------------------------------------------------------

    def _step(self) -> int:
        """Steps taken in the episode (crafter's counter, which also sets the time of day)."""
        return int(self._cenv._step or 0)

    def _read(self) -> None:
        """Read the world, the player and the creatures into grids (the whole state, every call)."""
        cenv = self._cenv
        world, player = cenv._world, cenv._player
        if player is not self._player:  # a new episode
            self._player = player
            self._explore_target = None
            self._recovering = False
            self._last_health = int(player.health)
            self._hurt_step = -(10**9)
            self._dodge_step = -(10**9)
            self._settled_at = None
        if player.health < self._last_health:
            self._hurt_step = cenv._step or 0
        self._last_health = int(player.health)
        self.world, self.player = world, player
        self.inv: Dict[str, int] = {k: int(v) for k, v in player.inventory.items()}
        self.pos = (int(player.pos[0]), int(player.pos[1]))
        self.facing = DIRECTIONS.index((int(player.facing[0]), int(player.facing[1])))
        ids = world._mat_ids
        mat = world._mat_map
        self.mat = mat
        self._id = ids
        self.mask = {name: mat == ids[name] for name in ids if name is not None}
        self.walkable = self.mask["grass"] | self.mask["sand"] | self.mask["path"]
        shape = mat.shape
        self.occupied = np.zeros(shape, bool)
        self.creatures: Dict[str, np.ndarray] = {
            k: np.zeros(shape, bool) for k in ("Cow", "Zombie", "Skeleton", "Arrow", "Plant")
        }
        for obj in world.objects:
            if obj is player:
                continue
            x, y = int(obj.pos[0]), int(obj.pos[1])
            self.occupied[x, y] = True
            kind = type(obj).__name__
            if kind in self.creatures:
                self.creatures[kind][x, y] = True
        self.free = self.walkable & ~self.occupied
        self.free[self.pos] = False
        self._costs: Dict[bool, np.ndarray] = {}
        self._memo: Dict[str, Any] = {}

    def _cost(self, avoid_lava_margin: bool) -> np.ndarray:
        """Cost of entering each cell for the current inventory (see the class docstring), cached per call."""
        if avoid_lava_margin in self._costs:
            return self._costs[avoid_lava_margin]
        inv, m = self.inv, self.mask
        cost = np.full(self.mat.shape, _INF)
        cost[self.walkable] = 1.0
        for material, tool in MINED.items():
            if tool is None or inv[tool] > 0:
                cost[m[material]] = 3.0
        if inv["stone"] > 0 and inv["wood_pickaxe"] > 0:
            cost[m["water"]] = 5.0
        # A cow is hit (or waits to move away), a zombie or skeleton fought: dearer, not forbidden.
        cost[self.creatures["Cow"]] += 3.0
        enemies = self.creatures["Zombie"] | self.creatures["Skeleton"]
        cost[enemies] += 5.0
        # Keep away from zombies (a zombie next to the player hits for 2, 7 when asleep) and out of the skeletons' and
        # arrows' lines of fire (2 per arrow).
        near_zombie = _dilate4(self.creatures["Zombie"])
        cost[near_zombie & ~enemies] += 4.0
        cost[_dilate4(near_zombie) & ~near_zombie] += 2.0
        # After a dodge, for a few steps, far dearer: else the next route steps straight back into the line.
        step = self._step()
        cost[self._line_of_fire()] += 30.0 if step - self._dodge_step <= 8 else 6.0
        cost[self.creatures["Arrow"]] += 2.0
        cost[self.creatures["Plant"]] = _INF
        cost[m["lava"]] = _INF
        if avoid_lava_margin:
            cost[_dilate4(m["lava"])] = _INF
        self._costs[avoid_lava_margin] = cost
        return cost

    def _line_of_fire(self) -> np.ndarray:
        """Cells an arrow can reach in a straight line: up to 5 cells from a skeleton, 4 ahead of an arrow."""
        if "fire" in self._memo:
            return self._memo["fire"]
        fire = np.zeros(self.mat.shape, bool)
        self._memo["fire"] = fire
        flies = self.walkable | self.mask["water"] | self.mask["lava"]
        width, height = fire.shape
        rays = []
        for obj in self.world.objects:
            kind = type(obj).__name__
            if kind == "Skeleton":
                rays += [(obj.pos, d, 5) for d in DIRECTIONS]
            elif kind == "Arrow":
                rays.append((obj.pos, tuple(obj.facing), 4))
        for pos, (dx, dy), reach in rays:
            x, y = int(pos[0]), int(pos[1])
            for _ in range(reach):
                x, y = x + dx, y + dy
                if not (0 <= x < width and 0 <= y < height and flies[x, y]):
                    break
                fire[x, y] = True
        return fire

    def _search(self, goal: np.ndarray, adjacent: bool = True, max_cost: float = _INF) -> Optional[List[Tuple[int, int]]]:
        """Route to the goal avoiding the cells beside lava, or, when no such route exists, just the lava."""
        return self._search_cost(goal, adjacent, max_cost)[0]

    def _search_cost(
        self, goal: np.ndarray, adjacent: bool = True, max_cost: float = _INF
    ) -> Tuple[Optional[List[Tuple[int, int]]], float]:
        """:meth:`_search` and the route's cost."""
        if not np.any(goal):
            return None, _INF
        for avoid in (True, False):
            path, cost = _plan(self._cost(avoid), self.pos, goal, adjacent, self.facing, max_cost)
            if path is not None:
                return path, cost
        return None, _INF

    # ------------------------------------------------------------------------------------------------------------
    # Primitive actions
    # ------------------------------------------------------------------------------------------------------------

    def _toward(self, cell: Tuple[int, int]) -> int:
        """
        Action for the neighbouring ``cell``: ``do`` if the player faces it and it is blocked (a material to mine, a
        creature, water to drink), ``place_stone`` on water to cross, else the move toward it (which walks there if it
        is free, else only turns the player to face it).
        """
        d = DIRECTIONS.index((cell[0] - self.pos[0], cell[1] - self.pos[1]))
        if self.free[cell]:
            return MOVE_ACTIONS[d]
        if d != self.facing:
            return MOVE_ACTIONS[d]
        if self.creatures["Arrow"][cell] or self.creatures["Plant"][cell]:
            return A["noop"]  # an arrow flies on by itself; hitting it does nothing
        if self.mask["water"][cell] and not self._drinking:
            return A["place_stone"]  # bridge: place a stone on the water, mine it next
        return A["do"]

    def _follow(self, path: List[Tuple[int, int]]) -> int:
        """First action along a route from :func:`plan_path`."""
        return self._toward(path[1])

    def _neighbour_cells(self) -> List[Tuple[int, int]]:
        x, y = self.pos
        width, height = self.mat.shape
        return [(x + dx, y + dy) for dx, dy in DIRECTIONS if 0 <= x + dx < width and 0 <= y + dy < height]

    def _adjacent(self, mask: np.ndarray) -> Optional[Tuple[int, int]]:
        """A neighbouring cell in ``mask``, the faced one first."""
        x, y = self.pos
        dx, dy = DIRECTIONS[self.facing]
        cells = [(x + dx, y + dy)] + self._neighbour_cells()
        for cell in cells:
            if 0 <= cell[0] < mask.shape[0] and 0 <= cell[1] < mask.shape[1] and mask[cell]:
                return cell
        return None

    def _near(self, station: str) -> np.ndarray:
        """Cells whose 3x3 square (crafter's ``nearby`` for ``make``) holds the ``station`` material."""
        return _dilate8(self.mask[station])

    def _craft_spot_goal(self, stations: Sequence[str]) -> np.ndarray:
        goal = np.ones(self.mat.shape, bool)
        for station in stations:
            goal &= self._near(station)
        return goal

    def _place_goal(self, name: str, requirement: Optional[np.ndarray] = None) -> np.ndarray:
        """
        ``(4, W, H)`` goal of :func:`plan_path` for placing ``name``: standing on the cell (meeting ``requirement``)
        and facing, along ``DIRECTIONS[d]``, a cell crafter accepts for it (an allowed material, no creature).
        """
        where = np.zeros(self.mat.shape, bool)
        for material in self._constants.place[name]["where"]:
            if material in self.mask:
                where |= self.mask[material]
        where &= ~self.occupied
        where[self.pos] = False
        goal = np.stack([_shift(where, dx, dy) for dx, dy in DIRECTIONS])
        if requirement is not None:
            goal &= requirement[None]
        return goal

    def _place(self, name: str, requirement: Optional[np.ndarray] = None, max_cost: float = _INF) -> Optional[int]:
        """Place ``name`` (from ``place_*``) on a free cell in front, walking to one (meeting ``requirement``) first."""
        goal = self._place_goal(name, requirement)
        if goal[self.facing][self.pos]:
            return A[f"place_{name}"]
        path = self._search(goal, adjacent=False, max_cost=max_cost)
        if path is None or len(path) < 2:
            return None
        return self._follow(path)

    def _can_make(self, item: str) -> bool:
        info = self._constants.make[item]
        nearby, _ = self.world.nearby(self.player.pos, 1)
        return all(s in nearby for s in info["nearby"]) and all(self.inv[k] >= v for k, v in info["uses"].items())

    def _make_at_spot(self, item: str, max_cost: float = _INF) -> Optional[int]:
        """Make ``item`` here if a station is near, else walk to the nearest spot with its ``nearby`` stations."""
        if self._can_make(item):
            return A[f"make_{item}"]
        path = self._search(self._craft_spot_goal(self._constants.make[item]["nearby"]), adjacent=False, max_cost=max_cost)
        if path is None or len(path) < 2:
            return None
        return self._follow(path)

    def _collect(self, material: str, max_cost: float = _INF) -> Optional[int]:
        """Face and ``do`` the nearest reachable cell of ``material`` (or of a creature kind, e.g. ``"Cow"``)."""
        goal = self.creatures[material] if material in self.creatures else self.mask[material]
        path = self._search(goal, adjacent=True, max_cost=max_cost)
        if path is None:
            return None
        return self._follow(path)

    # ------------------------------------------------------------------------------------------------------------
    # Goals
    # ------------------------------------------------------------------------------------------------------------

    def _distance_to(self, kinds: Sequence[str]) -> float:
        """Manhattan distance to the nearest creature of these kinds (``inf`` if none)."""
        cells = np.argwhere(np.logical_or.reduce([self.creatures[k] for k in kinds]))
        if len(cells) == 0:
            return _INF
        return float(np.min(np.abs(cells - np.array(self.pos)).sum(axis=1)))

    def _fight(self) -> Optional[int]:
        """Hit an adjacent zombie or skeleton (chasing skeletons only walks into their arrows: they back off)."""
        enemy = self._adjacent(self.creatures["Zombie"] | self.creatures["Skeleton"])
        if enemy is not None:
            return self._toward(enemy)
        fire = self._line_of_fire()
        if not fire[self.pos]:
            return None
        # In a skeleton's (or an arrow's) line of fire: wall it off if it is in front, else step out of the line.
        x, y = self.pos
        dx, dy = DIRECTIONS[self.facing]
        for i in range(1, 6):
            cell = (x + i * dx, y + i * dy)
            if not (0 <= cell[0] < self.mat.shape[0] and 0 <= cell[1] < self.mat.shape[1]) or not fire[cell]:
                break
            if self.creatures["Skeleton"][cell] or self.creatures["Arrow"][cell]:
                front = (x + dx, y + dy)
                if self.inv["stone"] > 0 and not self.occupied[front]:
                    return A["place_stone"]
                break
        safe = ~fire & (self._cost(True) < _INF)
        path = self._search(safe, adjacent=False, max_cost=4.0)
        if path is not None and len(path) >= 2 and self.free[path[1]]:
            self._dodge_step = self._step()
            return self._follow(path)
        return None

    def _reach(self, value: int, low: int) -> float:
        """
        How far (route cost) to go for water or a cow when drink or food is at ``value``: nowhere while it is high,
        a few steps while it is below the top (more at dusk, before the night), anywhere once it is at most ``low``,
        except at night or with little health (zombies crowd the grass at night): then only near, unless it is gone.
        """
        step = self._step()
        daylight = self.world.daylight
        # the light is falling: the day's first part, before its darkest step (daylight 0 at 70% of crafter's day)
        dusk = self.dark <= daylight < 0.8 and (step % DAY_LENGTH) < 0.7 * DAY_LENGTH
        reach = 0.0
        if value <= 6:
            reach = 15.0 if dusk and self.inv["health"] > self.health_low + 2 else 8.0
        if value <= low:
            if daylight >= 0.5 and self.inv["health"] > self.health_low + 2:
                reach = _INF
            else:
                reach = max(reach, 30.0 if value == 0 else 10.0)
        return reach

    def _safe_to_sleep(self) -> bool:
        """
        No zombie or skeleton close and not hurt in the last steps (a sleeper takes 7 from a zombie, and wakes when
        hurt); with no energy left (which costs health) only an adjacent enemy stops it.
        """
        step = self._step()
        if self.inv["energy"] <= 1:
            return self._distance_to(("Zombie", "Skeleton")) > 1
        return (
            self._distance_to(("Zombie",)) > 3
            and self._distance_to(("Skeleton",)) > 3
            and self._distance_to(("Arrow",)) > 2
            and step - self._hurt_step > 3
        )

    def _survive(self) -> Optional[Tuple[str, int]]:
        """Drink, eat, recover health, sleep, wait the night out (see the class docstring); ``(goal, action)``."""
        inv = self.inv
        water = self._adjacent(self.mask["water"])
        if water is not None and inv["drink"] < 9:
            self._drinking = True
            return "drink", self._toward(water)
        cow = self._adjacent(self.creatures["Cow"])
        if cow is not None and inv["food"] <= self.food_top_up:
            return "eat", self._toward(cow)
        for value, need in sorted([(inv["drink"], "drink"), (inv["food"], "eat")]):
            reach = self._reach(value, self.drink_low if need == "drink" else self.food_low)
            if reach <= 0:
                continue
            if need == "drink":
                self._drinking = True
                action = self._collect("water", max_cost=reach)
                self._drinking = False
            else:
                action = self._collect("Cow", max_cost=reach)
            if action is not None:
                return need, action
        # Health comes back (1 per ~26 steps, twice as fast asleep) while food, drink and energy are above 0: with
        # little of it left, rest in a shelter until it is back rather than meet the next zombie or arrow.
        if inv["health"] <= self.health_low:
            self._recovering = True
        elif inv["health"] >= self.health_low + 4:
            self._recovering = False
        if self._recovering and not (inv["iron_pickaxe"] > 0 and self._tech_target_near(6.0)):
            action = self._rest(sleep=inv["energy"] < 9)
            if action is not None:
                return "recover", action
        if inv["energy"] <= self.energy_low:
            action = self._rest(sleep=True)
            if action is not None:
                return "sleep", action
        if self.night_shelter and self.world.daylight < self.dark and not self._tech_target_near(12.0):
            # Wait the dark out in a shelter (sleeping while energy is not full): zombies crowd the grass at night.
            action = self._rest(sleep=inv["energy"] < 9)
            if action is not None:
                return "night", action
        return None

    def _tech_target_near(self, max_cost: float) -> bool:
        """Whether the next tech-tree target (material to collect, or station spot to craft at) is within reach."""
        inv = self.inv
        if inv["iron_pickaxe"] > 0:
            goal, adjacent = self.mask["diamond"], True
        elif inv["stone_pickaxe"] > 0 and (inv["coal"] == 0 or inv["iron"] == 0):
            goal, adjacent = np.zeros(self.mat.shape, bool), True
            if inv["coal"] == 0:
                goal |= self.mask["coal"]
            if inv["iron"] == 0:
                goal |= self.mask["iron"]
        elif inv["stone_pickaxe"] > 0:
            goal, adjacent = self._craft_spot_goal(("table", "furnace")), False
        elif inv["wood_pickaxe"] > 0 and inv["stone"] == 0:
            goal, adjacent = self.mask["stone"], True
        elif inv["wood"] == 0:
            goal, adjacent = self.mask["tree"], True
        else:
            goal, adjacent = self._craft_spot_goal(("table",)), False
        if not adjacent and goal[self.pos]:
            return True
        return self._search(goal, adjacent=adjacent, max_cost=max_cost) is not None

    def _shelter_goal(self) -> np.ndarray:
        """
        Cells (walkable, or rock to dig into) with at most one walkable neighbour and at most one walkable cell in
        their 3x3 square (a dead end, or a pocket dug into the rock), not beside water and at least 2 cells from lava.
        """
        if "shelter" in self._memo:
            return self._memo["shelter"].copy()
        walkable = self.walkable
        around = sum(_shift(walkable, dx, dy).astype(np.int8) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy)
        shelter = (self._cost(True) < _INF) & (_count4(walkable) <= 1) & (around <= 1) & ~self.occupied
        shelter &= ~_dilate8(self.mask["lava"]) & ~_dilate4(self.mask["water"])
        # out of the skeletons' reach (they shoot from 5 cells and wander the tunnels)
        shelter &= ~self._skeleton_zone()
        self._memo["shelter"] = shelter
        return shelter.copy()

    def _skeleton_zone(self) -> np.ndarray:
        """Cells within 5 (Chebyshev) of a skeleton or in a line of fire: skeletons shoot from 5 cells."""
        if "skeleton_zone" not in self._memo:
            self._memo["skeleton_zone"] = _dilate8(self.creatures["Skeleton"], 5) | self._line_of_fire()
        return self._memo["skeleton_zone"]

    def _grass_distance(self, cap: int = 10) -> np.ndarray:
        """Steps (Manhattan, through anything) to the nearest grass, capped at ``cap``: zombies spawn on grass."""
        if "grass_distance" in self._memo:
            return self._memo["grass_distance"]
        reached = self.mask["grass"].copy()
        dist = np.where(reached, 0, cap).astype(np.int16)
        for i in range(1, cap):
            grown = _dilate4(reached)
            dist[grown & ~reached] = i
            reached = grown
        self._memo["grass_distance"] = dist
        return dist

    def _rest(self, sleep: bool) -> Optional[int]:
        """
        Go to a shelter, as far from the grass as one is near (zombies spawn on the grass and chase the player from 8
        cells: a pocket deep in the rock is rarely found), close the cell in front with a stone, and sleep there (when
        ``sleep`` and safe) or wait.

        A sleeper cannot be walled in on all four sides: facing a cell means moving into it unless it is blocked, so
        the cell the player came from stays open; a dead end leaves that one way in.

        :param sleep: Whether to sleep once sheltered (else ``noop``).
        :return: The action, or ``None`` when no shelter is reachable.
        """
        open_cells = self.walkable | self.mask["water"] | self.mask["lava"]
        n_open = sum(bool(open_cells[c]) for c in self._neighbour_cells())
        x, y = self.pos
        dx, dy = DIRECTIONS[self.facing]
        front = (x + dx, y + dy)
        inside = 0 <= front[0] < self.mat.shape[0] and 0 <= front[1] < self.mat.shape[1]
        front_open = inside and bool(open_cells[front]) and not self.occupied[front]
        sheltered = n_open <= 1 or (front_open and n_open <= 2 and self.inv["stone"] > 0)
        shelter = self._shelter_goal()
        here_ok = sheltered and not self._skeleton_zone()[self.pos]
        shelter[self.pos] = False
        grass_distance = self._grass_distance()
        step = self._step()
        settled = self._settled_at
        if here_ok and settled is not None and settled[0] == self.pos and step - settled[1] <= 10:
            # Settled here lately with nothing better around: skip the search (the world changes slowly).
            return self._settle(front_open, sleep, deep=settled[2])
        # One Dijkstra field serves all the tiers (the shelters exclude the cells beside lava themselves).
        field: Optional[Tuple[np.ndarray, List[int]]] = None
        for min_distance, max_cost in ((8, 40.0), (5, 30.0), (3, 20.0), (0, 20.0)):
            if here_ok and grass_distance[self.pos] >= min_distance:
                self._settled_at = (self.pos, step, min_distance >= 5)
                return self._settle(front_open, sleep, deep=min_distance >= 5)
            if field is None:
                field = _field(self._cost(True), self.pos, 40.0)
            dist, parent = field
            candidates = np.where(shelter & (grass_distance >= min_distance), dist, _INF)
            best = np.unravel_index(int(np.argmin(candidates)), candidates.shape)
            if candidates[best] <= max_cost:
                path = _route(parent, self.mat.shape[1], (int(best[0]), int(best[1])))
                if len(path) >= 2:
                    return self._follow(path)
        if sheltered:  # skeletons about, but nowhere better
            return self._settle(front_open, sleep, deep=False)
        return None

    def _settle(self, front_open: bool, sleep: bool, deep: bool) -> int:
        """In a shelter: close the cell in front if it is open, then sleep or wait."""
        if front_open and self.inv["stone"] > 0:
            return A["place_stone"]
        # A zombie that finds the sleeper hits it for 7: sleep only with the health to take that, or deep in the rock
        # with no zombie within its chasing range, or when out of energy (which costs health too).
        health = self.inv["health"]
        can_take_it = health >= 8 or (deep and health >= 5 and self._distance_to(("Zombie",)) > 8)
        if not (can_take_it or self.inv["energy"] <= 1):
            return A["noop"]
        return A["sleep"] if sleep and self._safe_to_sleep() else A["noop"]

    def _idle(self) -> Optional[int]:
        """Nothing left to do or reach: wait in a shelter, sleeping through the dark while energy is not full."""
        energy = self.inv["energy"]
        return self._rest(sleep=energy < 9 and (self.world.daylight < 0.5 or energy <= 6))

    def _wood_budget(self) -> Tuple[int, int]:
        """(wood the next tech-tree step needs, wood worth gathering while trees are near), at most 9."""
        inv = self.inv
        pickaxes = sum(inv[k] == 0 for k in ("wood_pickaxe", "stone_pickaxe", "iron_pickaxe"))
        swords = sum(inv[k] == 0 for k in ("wood_sword", "stone_sword")) if self.make_swords else 0
        tables = 0
        if inv["iron_pickaxe"] == 0:
            # one table for the base (if none was placed yet) and one spare for a table-and-furnace near the iron
            tables = 2 if self.player.achievements["place_table"] == 0 else 1
        want = min(9, pickaxes + swords + tables * self.table_wood)
        need = 1 if pickaxes else 0
        if inv["wood_pickaxe"] == 0 and not self.mask["table"].any():
            need = self.table_wood + 1
        return need, want

    def _progress(self) -> Optional[Tuple[str, int]]:
        """The next tech-tree step (see the class docstring): ``(goal, action)``, or ``None`` if none is reachable."""
        inv, T, F = self.inv, self.table_wood, self.furnace_stone
        # Craft whatever is affordable while at a station (pickaxes first; swords from spare resources only).
        wood_reserve = sum(inv[k] == 0 for k in ("wood_pickaxe", "stone_pickaxe", "iron_pickaxe"))
        for item in ("wood_pickaxe", "stone_pickaxe", "iron_pickaxe"):
            if inv[item] == 0 and self._can_make(item):
                return f"make_{item}", A[f"make_{item}"]
        if self.make_swords:
            if inv["wood_sword"] == 0 and inv["wood"] - 1 >= wood_reserve and self._can_make("wood_sword"):
                return "make_wood_sword", A["make_wood_sword"]
            # keep the stone for a furnace until the iron pickaxe is made (a new one may be needed near the iron)
            stone_reserve = (inv["stone_pickaxe"] == 0) + (F if inv["iron_pickaxe"] == 0 else 0)
            if (
                inv["stone_sword"] == 0
                and inv["wood"] - 1 >= wood_reserve
                and inv["stone"] - 1 >= stone_reserve
                and self._can_make("stone_sword")
            ):
                return "make_stone_sword", A["make_stone_sword"]

        need_wood, want_wood = self._wood_budget()
        if inv["wood"] < need_wood:
            action = self._collect("tree")
            if action is not None:
                return "collect_wood", action
        elif inv["wood"] < want_wood and inv["wood_pickaxe"] == 0:
            action = self._collect("tree", max_cost=20.0)
            if action is not None:
                return "collect_wood", action

        if inv["wood_pickaxe"] == 0:
            action = self._make_at_spot("wood_pickaxe", max_cost=self.near_cost)
            if action is not None:
                return "make_wood_pickaxe", action
            if inv["wood"] >= T + 1:
                # The first table goes at the edge of the rock, where the pickaxes will be made and used.
                action = self._place("table", _dilate8(self.mask["stone"], 2), max_cost=60.0)
                if action is None:
                    action = self._place("table")
                if action is not None:
                    return "place_table", action
            action = self._make_at_spot("wood_pickaxe")
            if action is not None:
                return "make_wood_pickaxe", action
            return None

        if inv["stone_pickaxe"] == 0:
            want_stone = min(9, 1 + (self.make_swords and inv["stone_sword"] == 0) + F + 1)
            if inv["stone"] < 1:
                action = self._collect("stone")
                if action is not None:
                    return "collect_stone", action
            elif inv["stone"] < want_stone:
                action = self._collect("stone", max_cost=8.0)
                if action is not None:
                    return "collect_stone", action
            return self._station_make("stone_pickaxe")

        if inv["iron_pickaxe"] == 0:
            # The first furnace goes beside the base table, right after the stone pickaxe (a cell with both in its 3x3
            # square is where the iron pickaxe will be made, unless the iron is far and new stations are cheaper).
            if self.player.achievements["place_furnace"] == 0 and self._spot_reachable(("table",), self.near_cost):
                if inv["stone"] < F:
                    action = self._collect("stone", max_cost=self.near_cost)
                    if action is not None:
                        return "collect_stone", action
                else:
                    action = self._station_place_furnace()
                    if action is not None:
                        return "place_furnace", action
            if inv["coal"] == 0 or inv["iron"] == 0:
                goal = np.zeros(self.mat.shape, bool)
                if inv["coal"] == 0:
                    goal |= self.mask["coal"]
                if inv["iron"] == 0:
                    goal |= self.mask["iron"]
                path = self._search(goal)
                if path is not None:
                    name = "collect_iron" if self.mask["iron"][path[-1]] else "collect_coal"
                    return name, self._follow(path)
                return None
            if inv["wood"] < 1:
                return None
            choice = self._station_make("iron_pickaxe")
            if choice is None and inv["stone"] < F:
                action = self._collect("stone")
                if action is not None:
                    return "collect_stone", action
            return choice

        if inv["diamond"] == 0 or not self._episode_ends_on_diamond():
            action = self._collect("diamond")
            if action is not None:
                return "collect_diamond", action
        return None

    def _episode_ends_on_diamond(self) -> bool:
        return bool(getattr(self.env.unwrapped, "terminate_on_diamond", False))

    def _spot_reachable(self, stations: Sequence[str], max_cost: float) -> bool:
        goal = self._craft_spot_goal(stations)
        if goal[self.pos]:
            return True
        return self._search(goal, adjacent=False, max_cost=max_cost) is not None

    def _station_make(self, item: str) -> Optional[Tuple[str, int]]:
        """
        Make ``item`` at the nearest spot with its ``nearby`` stations when it is near; else build the stations here
        (a table, then a furnace beside it, mining the stone first) when the wood and stone allow, which keeps the
        player in the rock instead of walking back over the grass; else walk back to the nearest spot.
        """
        if self._can_make(item):
            return f"make_{item}", A[f"make_{item}"]
        info = self._constants.make[item]
        stations = tuple(info["nearby"])
        path, spot_cost = self._search_cost(self._craft_spot_goal(stations), adjacent=False)
        if path is not None and len(path) >= 2 and spot_cost <= self.near_cost:
            return f"make_{item}", self._follow(path)
        uses = info["uses"]
        spare_wood = self.inv["wood"] - uses.get("wood", 0)
        spare_stone = self.inv["stone"] - uses.get("stone", 0)
        wants_furnace = "furnace" in stations
        table_near = self._spot_reachable(("table",), self.near_cost)
        if table_near and wants_furnace:
            if spare_stone >= self.furnace_stone:
                action = self._station_place_furnace()
                if action is not None:
                    return "place_furnace", action
            else:
                action = self._collect("stone", max_cost=8.0)
                if action is not None:
                    return "collect_stone", action
        elif not table_near and spare_wood >= self.table_wood:
            stone_ok = not wants_furnace or spare_stone >= self.furnace_stone
            if not stone_ok:
                action = self._collect("stone", max_cost=8.0)
                if action is not None:
                    return "collect_stone", action
            else:
                action = self._place("table", max_cost=self.near_cost)
                if action is not None:
                    return "place_table", action
        if path is not None and len(path) >= 2:
            return f"make_{item}", self._follow(path)
        return None

    def _station_place_furnace(self) -> Optional[int]:
        """Place the furnace from a cell next to a table, so that cell has both in its 3x3 square."""
        if self.inv["stone"] < self.furnace_stone:
            return None
        return self._place("furnace", self._near("table"))

    def _explore(self) -> int:
        """Walk to random reachable cells (when no goal is reachable)."""
        for _ in range(2):
            target = self._explore_target
            if target is None or target == self.pos:
                cells = np.argwhere(self.walkable & ~_dilate4(self.mask["lava"]))
                if len(cells) == 0:
                    return A["noop"]
                cell = cells[self.rng.integers(len(cells))]
                target = (int(cell[0]), int(cell[1]))
                self._explore_target = target
            goal = np.zeros(self.mat.shape, bool)
            goal[target] = True
            path = self._search(goal, adjacent=False)
            if path is not None and len(path) >= 2:
                return self._follow(path)
            self._explore_target = None
        return A["noop"]

    def act(self) -> int:
        """
        The expert's action for the environment's current state.

        :return: An action index (see :data:`sb3_forger.envs.crafter.ACTION_NAMES`).
        """
        self._read()
        self._drinking = False
        if self.player.sleeping:
            self._set_goal("asleep")
            return A["noop"]
        action = self._fight()
        if action is not None:
            self._set_goal("fight")
            return action
        for decide in (self._survive, self._progress):
            choice = decide()
            if choice is not None:
                self._set_goal(choice[0])
                return int(choice[1])
        action = self._idle()
        if action is not None:
            self._set_goal("idle")
            return action
        if self.world.daylight < 0.5:
            self._set_goal("wait")
            return A["noop"]
        self._set_goal("explore")
        return self._explore()

    def _set_goal(self, goal: str) -> None:
        if self.verbose and goal != self.goal:
            print(f"step {self._step()}: {goal} {self.inv}")
        self.goal = goal

    def __call__(self, obs: Any) -> int:
        """
        Choose an action (the observation is ignored: the expert reads the environment's state).

        :param obs: The observation (unused).
        :return: An action index.
        """
        return self.act()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(make_swords={self.make_swords})"
