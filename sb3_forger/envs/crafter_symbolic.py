"""
Crafter with a symbolic observation instead of pixels (what Craftax-Classic calls its symbolic observation).

:class:`CrafterSymbolicEnv` is :class:`~sb3_forger.envs.crafter.CrafterEnv` (same worlds, actions, rewards, infos,
terminations, time limits; the scripted :class:`~sb3_forger.experts.crafter.CrafterExpert` works on it unchanged)
whose observation is read from the world's state rather than drawn: no frame is rendered in ``reset`` or ``step``,
which makes a step several times cheaper. It is also an easier learning problem: the agent is told what each cell
holds instead of having to recognise textures, at night too.

Registered ids (see :data:`sb3_forger.registration.GYM_IDS`):

- ``sb3_forger/CrafterSymbolicObtainDiamond-v0``: as ``sb3_forger/CrafterObtainDiamond-v0`` (``reward="obtain_diamond"``,
  terminates on the diamond, truncated after 10000 steps);
- ``sb3_forger/CrafterSymbolic-v0``: as ``sb3_forger/Crafter-v0`` (crafter's own reward, 10000 steps).

Same dynamics as the pixel env: crafter's night-time rendering draws noise from ``world.random``, the RNG that also
moves and spawns the creatures, so a step that skipped the frame would change the rest of the episode. The symbolic
env makes exactly the draws the frame would have made (and discards them), so the same seed and the same actions
give the same episode in both envs.
"""

from typing import Any, Dict, Optional, Tuple, cast

import numpy as np
from gymnasium import spaces

from sb3_forger.envs.crafter import _INSTALL_HINT, CrafterEnv, _import_crafter

LOCAL_VIEW_MATERIALS: Tuple[str, ...] = (
    "water",
    "grass",
    "stone",
    "path",
    "sand",
    "tree",
    "lava",
    "coal",
    "iron",
    "diamond",
    "table",
    "furnace",
)
"""The material channels of ``local_view``, in ``crafter.constants.materials`` order (checked against crafter)."""

LOCAL_VIEW_OBJECTS: Tuple[str, ...] = ("cow", "zombie", "skeleton", "arrow", "plant")
"""The object channels of ``local_view`` that follow the materials (crafter's classes ``Cow``, ..., ``Plant``)."""

LOCAL_VIEW_CHANNELS: Tuple[str, ...] = LOCAL_VIEW_MATERIALS + LOCAL_VIEW_OBJECTS + ("plant_ripe",)
"""Every channel of ``local_view``, in order: materials, objects, and ``plant_ripe``, set together with ``plant`` on
a plant that can be eaten (the pixels show a ripe plant with its own texture; eating an unripe one does nothing)."""

FACING_DIRECTIONS: Tuple[Tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
"""The entries of the ``facing`` one-hot: crafter's ``player.facing`` ``(dx, dy)`` for left, right, up, down."""

_NIGHT_NOISE_BELOW = 0.5
"""Daylight under which crafter's ``LocalView._light`` draws its noise (``engine.py``)."""


class CrafterSymbolicEnv(CrafterEnv):
    """
    :class:`~sb3_forger.envs.crafter.CrafterEnv` with a symbolic ``Dict`` observation and no rendering per step.

    Observation ``Dict``:

    - ``local_view``: ``Box(0, 1, (height, width, 18), float32)``, the cells the pixel view shows (``9 x 7`` for the
      default ``view=(9, 9)``: crafter's view less the rows of its inventory bar), indexed ``[row y (top to bottom),
      column x (left to right), channel]``, the player at the centre cell (row 3, column 4 by default). The channels
      are :data:`LOCAL_VIEW_CHANNELS`: a one-hot of the cell's material, then a one-hot of the creature or plant on
      it (none: all zero), then ``plant_ripe``. Cells outside the world are all zero. The player has no channel: it
      is always at the centre cell, so the channel would be constant; what the pixels tell of it (where it faces,
      whether it sleeps) are ``facing`` and ``sleeping``. The centre cell shows the material under the player.
    - ``inventory``: as :class:`~sb3_forger.envs.crafter.CrafterEnv`'s (the counts in ``INVENTORY_KEYS`` order).
    - ``facing``: ``Box(0, 1, (4,), float32)``, a one-hot of the player's facing direction, in
      :data:`FACING_DIRECTIONS` order (left, right, up, down).
    - ``daylight``: ``Box(0, 1, (1,), float32)``, crafter's ``world.daylight`` (1 at noon, near 0 at midnight).
    - ``sleeping``: ``Box(0, 1, (1,), float32)``, 1 while the player sleeps.

    With ``render_mode="rgb_array"``, ``render()`` draws the frame on demand: the frame the pixel env would have
    observed at this step when ``render_size`` is the observation size (the night-time noise included), with no
    effect on the world's RNG.

    :param reward: See :class:`~sb3_forger.envs.crafter.CrafterEnv`.
    :param terminate_on_diamond: See :class:`~sb3_forger.envs.crafter.CrafterEnv`.
    :param area: World size in cells (crafter's ``area``).
    :param view: Size of the pixel view in cells (crafter's ``view``); ``local_view`` covers its part above the
        inventory bar.
    :param size: Size in pixels ``(width, height)`` of the frames the pixel env would observe: it sets how many
        noise values a night-time frame draws (so it must match the pixel env to share its dynamics) and the default
        ``render_size``.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param render_size: Size ``(width, height)`` of the frames ``render()`` returns; ``None``: ``size``.
    """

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
        super().__init__(
            reward=reward,
            terminate_on_diamond=terminate_on_diamond,
            area=area,
            view=view,
            size=size,
            render_mode=render_mode,
            render_size=render_size,
        )
        crafter = _import_crafter()
        if tuple(crafter.constants.materials) != LOCAL_VIEW_MATERIALS:
            raise RuntimeError(f"Unexpected crafter materials: this wrapper is written for crafter 1.8.3, {_INSTALL_HINT}")
        env = self._env
        view_cells, size_px = np.asarray(env._view), np.asarray(env._size)
        # crafter.Env.__init__'s split of the view: the bottom rows show the inventory, the rest is the local view
        item_rows = int(np.ceil(len(crafter.constants.items) / view_cells[0]))
        self._grid = (int(view_cells[0]), int(view_cells[1]) - item_rows)  # (width, height) in cells
        self._offset = (self._grid[0] // 2, self._grid[1] // 2)
        unit = size_px // view_cells
        # the local view's canvas in pixels, the shape of the noise a night-time frame draws (LocalView._noise)
        self._noise_shape = (self._grid[0] * int(unit[0]), self._grid[1] * int(unit[1]))

        n_channels = len(LOCAL_VIEW_CHANNELS)
        # material id of the world's map -> its one-hot row; ids crafter does not know (added by assigning a new
        # material name to a cell) stay all zero. World ids are fixed when the World is built, once per crafter.Env.
        self._material_rows = np.zeros((256, n_channels), np.float32)
        for name, index in env._world._mat_ids.items():
            if name in LOCAL_VIEW_MATERIALS:
                self._material_rows[index, LOCAL_VIEW_CHANNELS.index(name)] = 1.0
        objects = crafter.objects
        self._object_channels: Dict[type, int] = {
            cls: LOCAL_VIEW_CHANNELS.index(name)
            for cls, name in zip(
                (objects.Cow, objects.Zombie, objects.Skeleton, objects.Arrow, objects.Plant), LOCAL_VIEW_OBJECTS
            )
        }
        self._plant_class = objects.Plant
        self._ripe_channel = LOCAL_VIEW_CHANNELS.index("plant_ripe")
        self._facing_index = {direction: i for i, direction in enumerate(FACING_DIRECTIONS)}

        pixel_space = cast(spaces.Dict, self.observation_space)
        self.observation_space = spaces.Dict(
            {
                "local_view": spaces.Box(0.0, 1.0, (self._grid[1], self._grid[0], n_channels), np.float32),
                "inventory": pixel_space["inventory"],
                "facing": spaces.Box(0.0, 1.0, (len(FACING_DIRECTIONS),), np.float32),
                "daylight": spaces.Box(0.0, 1.0, (1,), np.float32),
                "sleeping": spaces.Box(0.0, 1.0, (1,), np.float32),
            }
        )
        # The world's RNG state before the draws of the frame just skipped (None: no draws, it was day). render()
        # restores it to draw the frame the pixel env observed, noise included.
        self._frame_rng_state: Optional[Tuple[Any, ...]] = None
        # crafter.Env.reset and step call self._obs(), which renders; an instance attribute shadows the method
        env._obs = self._skip_frame

    def _skip_frame(self) -> None:
        """Stand-in for ``crafter.Env._obs``: make the RNG draws of the frame, draw nothing."""
        world = self._env._world
        if world.daylight < _NIGHT_NOISE_BELOW:
            if self.render_mode == "rgb_array":
                self._frame_rng_state = world.random.get_state()
            # the same call as LocalView._noise, so exactly the same part of the stream is used up
            world.random.uniform(32, 127, self._noise_shape)
        else:
            self._frame_rng_state = None

    def _local_view(self) -> np.ndarray:
        world = self._env._world
        width, height = self._grid
        pos = self._env._player.pos
        # world coordinates of the view's top-left cell, and the part of the view inside the world
        x0, y0 = int(pos[0]) - self._offset[0], int(pos[1]) - self._offset[1]
        col0, row0 = max(0, -x0), max(0, -y0)
        col1, row1 = min(width, world.area[0] - x0), min(height, world.area[1] - y0)
        view = np.zeros((height, width, len(LOCAL_VIEW_CHANNELS)), np.float32)
        if col0 >= col1 or row0 >= row1:
            return view
        window = (slice(x0 + col0, x0 + col1), slice(y0 + row0, y0 + row1))
        # the world's maps are indexed [x, y]; the view is [y, x]
        view[row0:row1, col0:col1] = self._material_rows[world._mat_map[window].T]
        object_ids = world._obj_map[window].T
        # a Python loop over the few occupied cells only (the player's included)
        for row, col in zip(*np.nonzero(object_ids)):
            obj = world._objects[object_ids[row, col]]
            channel = self._object_channels.get(type(obj))
            if channel is None:
                continue
            view[row0 + row, col0 + col, channel] = 1.0
            if isinstance(obj, self._plant_class) and obj.ripe:
                view[row0 + row, col0 + col, self._ripe_channel] = 1.0
        return view

    def _observation(self, pov: Any, inventory: Dict[str, int]) -> Dict[str, np.ndarray]:
        player = self._env._player
        facing = np.zeros(len(FACING_DIRECTIONS), np.float32)
        facing[self._facing_index[(int(player.facing[0]), int(player.facing[1]))]] = 1.0
        return {
            "local_view": self._local_view(),
            "inventory": self._inventory_vector(inventory),
            "facing": facing,
            "daylight": np.array([self._env._world.daylight], np.float32),
            "sleeping": np.array([float(player.sleeping)], np.float32),
        }

    def render(self) -> Optional[np.ndarray]:  # type: ignore[override]
        """
        :return: With ``render_mode="rgb_array"``, an RGB ``uint8`` frame of ``render_size``, drawn now; ``None``
            otherwise or before the first ``reset``.
        """
        if self.render_mode != "rgb_array" or self._env._player is None:
            return None
        world_random = self._env._world.random
        state = world_random.get_state()
        if self._frame_rng_state is not None:
            world_random.set_state(self._frame_rng_state)
        try:
            frame = self._env.render(self.render_size)
        finally:
            world_random.set_state(state)
        return np.ascontiguousarray(frame, dtype=np.uint8)
