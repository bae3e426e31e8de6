"""
Crafter (https://github.com/danijar/crafter, PyPI ``crafter==1.8.3``) as a gymnasium environment: the project's
stand-in for MineRL's ObtainDiamond.

Crafter is a 64x64-pixel, Minecraft-like open world with survival stats, an inventory and a tech tree
(wood -> table -> wood pickaxe -> stone and coal -> stone pickaxe -> furnace -> iron -> iron pickaxe -> diamond).
:class:`CrafterEnv` wraps ``crafter.Env`` (which speaks the old gym 4-tuple API) and gives it:

- a ``Dict`` observation: ``pov`` (the ``uint8`` RGB frame, channel-last, which SB3 transposes for its CNN) and
  ``inventory`` (the counts in :data:`INVENTORY_KEYS` order, see :class:`CrafterEnv` for the dtype);
- ``Discrete(17)`` actions, named by :data:`ACTION_NAMES` in crafter's order;
- gymnasium seeding: ``reset(seed=s)`` rebuilds the same world (same first observation, same dynamics under the same
  actions); ``reset()`` draws a new world from the env's ``np_random``;
- reward modes ``"obtain_diamond"`` (:data:`OBTAIN_DIAMOND_REWARDS`), ``"crafter"`` (crafter's own) and ``"none"``.

Registered ids (see :data:`sb3_forger.registration.GYM_IDS`; making them needs crafter, registering them does not):

- ``sb3_forger/CrafterObtainDiamond-v0``: ``reward="obtain_diamond"``, the episode terminates when the diamond is
  obtained (or the player dies), truncated after 10000 steps;
- ``sb3_forger/Crafter-v0``: crafter's own reward, crafter's default length of 10000 steps;
- ``sb3_forger/CrafterSymbolicObtainDiamond-v0`` and ``sb3_forger/CrafterSymbolic-v0``: the same two with a
  symbolic observation (the cells around the player, one-hot, with the inventory, facing, daylight and sleep) that
  is read from the world instead of rendered: cheaper, and easier to learn from than pixels, with the same worlds and
  dynamics (:class:`sb3_forger.envs.crafter_symbolic.CrafterSymbolicEnv`).

Time limit: the wrapper disables crafter's own ``length`` (crafter would report the time limit as an ordinary
``done``, which cannot be told apart from death) and leaves the limit to gymnasium's ``TimeLimit``, added by
``gym.make`` from the registration's ``max_episode_steps``. So the limit is reported as ``truncated=True,
terminated=False`` and SB3 sees ``info["TimeLimit.truncated"]`` and bootstraps. A :class:`CrafterEnv` built
directly has no time limit; wrap it in ``gymnasium.wrappers.TimeLimit`` (or use ``gym.make``). 10000 steps is
crafter's default episode length (used by its benchmark and its own gym registration), about 33 day-night cycles
of 300 steps: enough to walk the whole tech tree, so in practice survival (food, water, sleep, zombies, lava), not the
clock, ends most episodes (MineRL's ObtainDiamond allows 18000 ticks for its longer crafting chain).
"""

import collections
from typing import Any, Dict, FrozenSet, Iterator, List, Optional, Set, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.registration import GYM_IDS

ACTION_NAMES: Tuple[str, ...] = (
    "noop",
    "move_left",
    "move_right",
    "move_up",
    "move_down",
    "do",
    "sleep",
    "place_stone",
    "place_table",
    "place_furnace",
    "place_plant",
    "make_wood_pickaxe",
    "make_stone_pickaxe",
    "make_iron_pickaxe",
    "make_wood_sword",
    "make_stone_sword",
    "make_iron_sword",
)
"""Action index -> crafter action name (crafter's ``data.yaml`` order, checked against ``crafter.constants``)."""

HEALTH_LOSS_CAUSES: Tuple[str, ...] = ("attack", "attack_asleep", "needs", "lava")
"""What can take the player's health in crafter 1.8.3, the keys of ``info["health_lost"]``: ``attack`` (a zombie's
hit or a skeleton's arrow, 2 points), ``attack_asleep`` (the same while the player slept: a zombie then deals 7),
``needs`` (a point lost because food, drink or energy is at 0) and ``lava`` (walking into lava takes all of it)."""

INVENTORY_KEYS: Tuple[str, ...] = (
    "health",
    "food",
    "drink",
    "energy",
    "sapling",
    "wood",
    "stone",
    "coal",
    "iron",
    "diamond",
    "wood_pickaxe",
    "stone_pickaxe",
    "iron_pickaxe",
    "wood_sword",
    "stone_sword",
    "iron_sword",
)
"""Order of the ``inventory`` observation vector: all of crafter's inventory entries, in ``data.yaml`` order (the
four survival stats first). Every entry lies in ``[0, 9]`` in crafter 1.8.3."""
VITALS: FrozenSet[str] = frozenset({"health", "food", "drink", "energy"})
"""The vital statistics among :data:`INVENTORY_KEYS`: counted in the inventory, but not items to collect."""

OBTAIN_DIAMOND_REWARDS: Dict[str, float] = {
    "collect_wood": 1.0,
    "place_table": 2.0,
    "make_wood_pickaxe": 4.0,
    "collect_stone": 8.0,
    "collect_coal": 16.0,
    "make_stone_pickaxe": 32.0,
    "place_furnace": 32.0,
    "collect_iron": 64.0,
    "make_iron_pickaxe": 128.0,
    "collect_diamond": 512.0,
}
"""
Reward of ``reward="obtain_diamond"``: crafter achievement -> reward paid the *first* time it happens in an episode
(later ones pay 0), like MineRL's ObtainDiamond (log 1, planks 2, stick 4, crafting table 4, wooden pickaxe 8,
cobblestone 16, furnace 32, stone pickaxe 32, iron ore 64, iron ingot 128, iron pickaxe 256, diamond 1024).

Crafter has no planks, sticks or ingots, so the values double along crafter's own tech tree instead:
wood 1, table 2, wood pickaxe 4, stone 8, coal 16 (both need the wood pickaxe; coal is needed later, for the iron
pickaxe), stone pickaxe 32 and furnace 32 (siblings, both built from stone; MineRL also pays furnace = stone pickaxe),
iron 64, iron pickaxe 128, diamond 512 (MineRL's diamond is 4x its iron pickaxe, kept here). An episode that reaches
the diamond earns 799. The keys are achievements rather than inventory counts because the table and the furnace are
placed blocks, not items, and because an achievement counter only goes up (an inventory count can be spent and
re-collected, which must not pay again).
"""

REWARD_MODES: Tuple[str, ...] = ("obtain_diamond", "crafter", "none")

TECH_TREE: Tuple[str, ...] = tuple(OBTAIN_DIAMOND_REWARDS)
"""The achievements of the tech tree, in order (those ``sb3_forger/CrafterObtainDiamond-v0`` rewards)."""

CRAFTER_MAX_EPISODE_STEPS: int = GYM_IDS["sb3_forger/Crafter-v0"][2] or 10_000
"""Time limit of every registered Crafter id (crafter's default ``length``), enforced by gymnasium's ``TimeLimit``."""

DAY_LENGTH: int = 300
"""Env steps of one of crafter's day-night cycles (see :func:`daylight_at_step`)."""

NIGHT_DAYLIGHT: float = 0.35
"""Daylight below which it counts as night here (the scripted expert's default ``dark``): steps 161 to 259 of each
300-step day, a third of it, around the darkest step 210. Zombies spawn on grass in numbers that grow as the light
falls (crafter's ``Env._balance_chunk``)."""


def daylight_at_step(step: Any) -> np.ndarray:
    """
    Crafter's ``world.daylight`` after ``step`` steps of an episode (crafter 1.8.3's ``Env._update_time``): 0.80 at
    reset, 1 at step 60, 0 at step 210, on a cycle of :data:`DAY_LENGTH` steps.

    :param step: Steps since the episode's reset (an int or an array of them).
    :return: The daylight in ``[0, 1]``, one per step.
    """
    progress = (np.asarray(step, dtype=np.float64) / DAY_LENGTH) % 1 + 0.3
    return 1.0 - np.abs(np.cos(np.pi * progress)) ** 3


_NIGHT = np.flatnonzero(daylight_at_step(np.arange(DAY_LENGTH)) < NIGHT_DAYLIGHT)
NIGHT_STEPS: range = range(int(_NIGHT[0]), int(_NIGHT[-1]) + 1)
"""The steps of each day that count as night (daylight below :data:`NIGHT_DAYLIGHT`): ``range(161, 260)``."""


_CRAFTER_ENTRY_POINTS = ("sb3_forger.envs.crafter:CrafterEnv", "sb3_forger.envs.crafter_symbolic:CrafterSymbolicEnv")

#: The ids registered for :class:`CrafterEnv` and its symbolic subclass
#: (:class:`sb3_forger.envs.crafter_symbolic.CrafterSymbolicEnv`; see :data:`sb3_forger.registration.GYM_IDS`), with
#: their keyword arguments.
CRAFTER_ENV_IDS: Dict[str, Dict[str, Any]] = {
    env_id: kwargs for env_id, (entry_point, kwargs, _) in GYM_IDS.items() if entry_point in _CRAFTER_ENTRY_POINTS
}

_INSTALL_HINT = "pip install crafter==1.8.3  (or: pip install 'sb3-forger[crafter]')"


def _import_crafter() -> Any:
    try:
        import crafter
    except ImportError as e:
        raise ImportError(f"The Crafter environments need the `crafter` package: {_INSTALL_HINT}") from e
    return crafter


class _InsertionOrderedSet:
    """
    The subset of ``set`` that crafter's ``World`` uses for its per-chunk object sets (``add``, ``remove``,
    iteration, ``len``, ``in``), iterating in insertion order.

    Crafter keeps each chunk's objects in a plain ``set``; objects hash by ``id()``, so the iteration order depends on
    memory addresses. Crafter's creature balancing picks the creature to despawn by an index into that order, so
    with plain sets two envs with the same seed and the same actions diverge after a few dozen steps.
    """

    def __init__(self) -> None:
        self._items: Dict[Any, None] = {}

    def add(self, item: Any) -> None:
        self._items[item] = None

    def remove(self, item: Any) -> None:
        del self._items[item]

    def discard(self, item: Any) -> None:
        self._items.pop(item, None)

    def __iter__(self) -> Iterator[Any]:
        return iter(list(self._items))

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, item: Any) -> bool:
        return item in self._items


def _make_world_deterministic(world: Any) -> None:
    """
    Make every ``world.reset()`` (crafter calls it at the start of each episode, before generating the world) use
    :class:`_InsertionOrderedSet` chunks, so the world's dynamics depend only on its seed.

    :param world: The ``crafter.engine.World`` of a ``crafter.Env``.
    """
    original_reset = world.reset

    def reset(seed: Optional[int] = None) -> None:
        original_reset(seed=seed)
        world._chunks = collections.defaultdict(_InsertionOrderedSet)

    world.reset = reset


class CrafterEnv(gym.Env):
    """
    Crafter as a ``gymnasium.Env`` with a ``Dict`` observation.

    Observation ``Dict``:

    - ``pov``: ``Box(0, 255, (size[1], size[0], 3), uint8)``, the RGB frame crafter's agents see (local view and
      inventory bar), channel-last. SB3 recognises it as an image and transposes it for its CNN.
    - ``inventory``: ``Box(0, 9, (16,), float32)``, the counts in :data:`INVENTORY_KEYS` order. The values are whole
      numbers, but float32 is what SB3's ``MultiInputPolicy`` feeds its MLP branch (it casts to float anyway), what
      its replay buffers, ``VecNormalize`` and the env checkers handle without warnings; they are left unscaled, since
      they are small (0-9).

    ``info`` (``reset`` and ``step``): ``inventory`` (plain ``dict`` item -> ``int``, a copy), ``achievements``
    (achievement -> count so far this episode, a copy), and crafter's other entries: ``discount`` (0.0 once dead),
    ``semantic`` (the world's material/object id map), ``player_pos``, ``sleeping`` (whether the player is asleep);
    ``step`` also has ``reward``, crafter's own reward whatever the reward mode, and ``health_lost``: cause (each of
    :data:`HEALTH_LOSS_CAUSES`) -> health points it took in this step. Crafter changes health in three places per
    step: the needs tick of the player's own update (+1 when food, drink and energy have been above 0 for long
    enough, -1 when one of them has been at 0 for long enough), lava (all of it), then the hits of zombies and arrows.
    The needs tick is read from crafter's recovery counter (it returns to 0 exactly when a tick happens); what the
    step lost beyond it, away from lava, was hits.

    ``terminated`` when the player dies (health 0) or, with ``terminate_on_diamond``, when the diamond is collected.
    The env never truncates: the time limit is gymnasium's ``TimeLimit`` (see the module docstring).

    :param reward: ``"obtain_diamond"`` (:data:`OBTAIN_DIAMOND_REWARDS`, each achievement paid once per episode),
        ``"crafter"`` (crafter's own: +1 for each achievement unlocked for the first time in the episode, plus
        the change in health / 10) or ``"none"`` (always 0).
    :param terminate_on_diamond: End the episode (``terminated=True``) once the diamond is collected.
    :param area: World size in cells (crafter's ``area``).
    :param view: Size of the agent's view in cells (crafter's ``view``; the bottom rows show the inventory).
    :param size: Observation size in pixels ``(width, height)`` (crafter's ``size``).
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param render_size: Size ``(width, height)`` of the frames ``render()`` returns; ``None``: the observation size
        (then ``render()`` returns a copy of the last ``pov``, at no cost).
    """

    #: what the inventory vector counts, and which of its entries are not items to collect (read by HierarchicalForgER)
    inventory_keys: Tuple[str, ...] = INVENTORY_KEYS
    non_subgoal_items: FrozenSet[str] = VITALS

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        reward: str = "crafter",
        terminate_on_diamond: bool = False,
        area: Tuple[int, int] = (64, 64),
        view: Tuple[int, int] = (9, 9),
        size: Tuple[int, int] = (64, 64),
        render_mode: Optional[str] = None,
        render_size: Optional[Tuple[int, int]] = None,
    ) -> None:
        super().__init__()
        if reward not in REWARD_MODES:
            raise ValueError(f"Unknown reward mode {reward!r}, expected one of {REWARD_MODES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unsupported render_mode {render_mode!r}, expected None or 'rgb_array'")
        crafter = _import_crafter()
        # The wrapper hard-codes crafter 1.8.3's tables (so they can be imported without crafter): fail loudly if the
        # installed crafter disagrees rather than mislabel actions or inventory entries.
        if tuple(crafter.constants.actions) != ACTION_NAMES or tuple(crafter.constants.items) != INVENTORY_KEYS:
            raise RuntimeError(f"Unexpected crafter actions/items: this wrapper is written for crafter 1.8.3, {_INSTALL_HINT}")
        self.reward_mode = reward
        self._max_health = int(crafter.constants.items["health"]["max"])
        self.terminate_on_diamond = terminate_on_diamond
        self.render_mode = render_mode
        self.size = (int(size[0]), int(size[1]))
        self.render_size = self.size if render_size is None else (int(render_size[0]), int(render_size[1]))
        # length=None: crafter never ends an episode on time (TimeLimit does, see the module docstring). seed=0 only
        # keeps crafter from drawing a seed from numpy's global RNG; reset() sets the world seed every episode.
        self._env = crafter.Env(area=area, view=view, size=size, reward=True, length=None, seed=0)
        _make_world_deterministic(self._env._world)
        self.observation_space = spaces.Dict(
            {
                "pov": spaces.Box(0, 255, (self.size[1], self.size[0], 3), np.uint8),
                "inventory": spaces.Box(
                    0.0,
                    np.array([crafter.constants.items[k]["max"] for k in INVENTORY_KEYS], dtype=np.float32),
                    (len(INVENTORY_KEYS),),
                    np.float32,
                ),
            }
        )
        self.action_space = spaces.Discrete(len(ACTION_NAMES))
        self._pov: Optional[np.ndarray] = None
        self._obtained: Set[str] = set()

    @property
    def crafter_env(self) -> Any:
        """The wrapped ``crafter.Env`` (for tests and tools that set up world states directly)."""
        return self._env

    def _observation(self, pov: np.ndarray, inventory: Dict[str, int]) -> Dict[str, np.ndarray]:
        # crafter returns a transposed (non-contiguous) view; copy once so torch and the buffers get a plain array.
        self._pov = np.ascontiguousarray(pov, dtype=np.uint8)
        return {"pov": self._pov.copy(), "inventory": self._inventory_vector(inventory)}

    @staticmethod
    def _inventory_vector(inventory: Dict[str, int]) -> np.ndarray:
        return np.array([inventory[k] for k in INVENTORY_KEYS], dtype=np.float32)

    def _player_info(self) -> Dict[str, Any]:
        player = self._env._player
        return {
            "inventory": {k: int(player.inventory[k]) for k in INVENTORY_KEYS},
            "achievements": {k: int(v) for k, v in player.achievements.items()},
            "discount": 1.0 - float(player.health <= 0),
            "semantic": self._env._sem_view(),
            "player_pos": np.array(player.pos),
            "sleeping": bool(player.sleeping),
        }

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        """
        Start an episode in a new world.

        :param seed: Seeds ``np_random``; the world seed is drawn from it, so the same seed gives the same world and
            no seed gives the next world of the current stream.
        :param options: Unused.
        :return: The first observation and the info (see the class docstring; no ``reward`` entry).
        """
        super().reset(seed=seed)
        # crafter seeds episode k of an Env built with seed s by hash((s, k)), so a bare crafter reset would depend on
        # how many episodes this Env has played. Setting the seed and the counter every episode makes the world a
        # function of np_random alone (hash of a tuple of ints is stable across processes, unlike str hashes).
        self._env._seed = int(self.np_random.integers(0, 2**31 - 1))
        self._env._episode = 0
        pov = self._env.reset()
        self._obtained = set()
        info = self._player_info()
        return self._observation(pov, info["inventory"]), info

    def step(self, action: Any) -> Tuple[Dict[str, np.ndarray], float, bool, bool, Dict[str, Any]]:
        """
        :param action: Index into :data:`ACTION_NAMES`.
        :return: observation, reward, terminated, truncated (always ``False``, see the module docstring), info.
        """
        player = self._env._player
        health_before, recover_before, asleep_before = int(player.health), float(player._recover), bool(player.sleeping)
        pov, crafter_reward, _, crafter_info = self._env.step(int(action))
        info: Dict[str, Any] = {
            **crafter_info,
            "inventory": {k: int(crafter_info["inventory"][k]) for k in INVENTORY_KEYS},
            "achievements": {k: int(v) for k, v in crafter_info["achievements"].items()},
            "player_pos": np.array(crafter_info["player_pos"]),
            "sleeping": bool(player.sleeping),
            "reward": float(crafter_reward),
        }
        info["health_lost"] = self._health_lost(health_before, recover_before, asleep_before, info["inventory"]["health"])
        if self.reward_mode == "crafter":
            reward = float(crafter_reward)
        elif self.reward_mode == "obtain_diamond":
            reward = self._obtain_diamond_reward(info["achievements"])
        else:
            reward = 0.0
        terminated = info["inventory"]["health"] <= 0
        if self.terminate_on_diamond and info["achievements"]["collect_diamond"] > 0:
            terminated = True
        return self._observation(pov, info["inventory"]), reward, bool(terminated), False, info

    def _health_lost(
        self, health_before: int, recover_before: float, asleep_before: bool, health_after: int
    ) -> Dict[str, int]:
        lost = dict.fromkeys(HEALTH_LOSS_CAUSES, 0)
        player = self._env._player
        if self._env._world[player.pos][0] == "lava":
            lost["lava"] = health_before
            return lost
        # The counter moves by at most 2 a step and ticks past +25 or -15, so a reset to 0 from far away is a tick.
        ticked = player._recover == 0 and abs(recover_before) > 10
        needs = int(ticked and recover_before < 0 and health_before > 0)
        regained = int(ticked and recover_before > 0 and health_before < self._max_health)
        lost["needs"] = needs
        lost["attack_asleep" if asleep_before else "attack"] = max(0, health_before + regained - needs - health_after)
        return lost

    def _obtain_diamond_reward(self, achievements: Dict[str, int]) -> float:
        new: List[str] = [k for k in OBTAIN_DIAMOND_REWARDS if achievements[k] > 0 and k not in self._obtained]
        self._obtained.update(new)
        return float(sum(OBTAIN_DIAMOND_REWARDS[k] for k in new))

    def render(self) -> Optional[np.ndarray]:  # type: ignore[override]
        """
        :return: With ``render_mode="rgb_array"``, an RGB ``uint8`` frame of ``render_size`` (the last ``pov`` by
            default); ``None`` otherwise or before the first ``reset``.
        """
        if self.render_mode != "rgb_array" or self._pov is None:
            return None
        if self.render_size == self.size:
            return self._pov.copy()
        # crafter draws its night-time noise from the world's RNG, the same RNG that drives the creatures: an extra
        # render would change the rest of the episode. Restore the RNG state so rendering has no side effect.
        world_random = self._env._world.random
        state = world_random.get_state()
        frame = self._env.render(self.render_size)  # a tuple: crafter tests `size or default`
        world_random.set_state(state)
        return np.ascontiguousarray(frame, dtype=np.uint8)
