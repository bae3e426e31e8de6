"""
Action discretization: record demonstrations in an action space the agent does not have.

ForgER's agent is a DQN: it needs a finite set of actions. Experts often act in a continuous (LunarLanderContinuous,
CarRacing) or hybrid dict (MineRL) action space. This module maps expert actions onto an agent action set and
reports how much the mapping lost, so that the imperfection is visible:

- :class:`NearestActionDiscretizer` maps each continuous action to the nearest of ``n`` given actions, and
  :class:`DiscreteActionWrapper` makes the agent act in exactly that set in the continuous environment;
- :class:`FrameSkipDiscretizer` aggregates ``k`` frames of MineRL-style dict actions into one agent action;
- :func:`relabel_episode` / :func:`relabel_episodes` apply a nearest-action discretizer to recorded episodes,
  keeping the obs / acts alignment.

Named nearest-action sets are available through :func:`get_discretizer` (see :data:`DISCRETIZER_NAMES`).
"""

import dataclasses
from collections.abc import Mapping
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.demonstrations import Episode

__all__ = [
    "CAR_RACING_4_ACTIONS",
    "CAR_RACING_ACTIONS",
    "DISCRETIZER_NAMES",
    "LUNAR_LANDER_ACTIONS",
    "MINERL_ACTION_TABLE",
    "DiscreteActionWrapper",
    "FrameSkipDiscretizer",
    "FrameSkipResult",
    "NearestActionDiscretizer",
    "RelabelStats",
    "get_discretizer",
    "relabel_episode",
    "relabel_episodes",
]

LUNAR_LANDER_ACTIONS = np.array([[-1.0, 0.0], [-1.0, -1.0], [1.0, 0.0], [-1.0, 1.0]], dtype=np.float32)
"""
The 4 discrete LunarLander actions as continuous ``(main, lateral)`` actions, in the discrete env's order:
0 no-op, 1 left orientation engine, 2 main engine, 3 right orientation engine. Each one has exactly the effect of
the discrete action (full-power engines), and their nearest-action boundaries (``main = 0``, ``|lateral| = 0.5``)
are the continuous env's own engine thresholds.
"""

CAR_RACING_ACTIONS = np.array(
    [[0.0, 0.0, 0.0], [-0.6, 0.0, 0.0], [0.6, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.8]], dtype=np.float32
)
"""
5 CarRacing ``(steer, gas, brake)`` actions: 0 no-op, 1 steer left, 2 steer right, 3 gas, 4 brake. They are the
actions of gymnasium's own ``CarRacing(continuous=False)``, so an agent trained on the wrapped continuous env can
also be run on the discrete one.
"""

CAR_RACING_4_ACTIONS = CAR_RACING_ACTIONS[1:]
"""
4 CarRacing actions, the paper's size of action set: 0 steer left, 1 steer right, 2 gas, 3 brake (gymnasium's
discrete actions without the no-op, so the agent always steers, accelerates or brakes; coasting expert actions map
to the nearest of the four).
"""


def _as_float_matrix(actions: Any, name: str) -> np.ndarray:
    array = np.asarray(actions, dtype=np.float64)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (n, d) array of actions, got shape {np.shape(actions)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


class NearestActionDiscretizer:
    """
    Map continuous actions to the nearest of ``n`` discrete actions.

    The metric is the Euclidean distance after dividing each action dimension by its scale. With
    ``action_space`` given (a ``Box``), the scale is the dimension's range ``high - low``, so that a steering
    dimension spanning ``[-1, 1]`` does not outweigh a throttle spanning ``[0, 1]``; without it (or with
    ``normalize=False``) the plain Euclidean distance is used. Ties go to the lowest index. The reported
    distances are in the same (scaled) units.

    :param actions: The discrete action set, shape ``(n, d)``: ``actions[i]`` is the continuous action that
        discrete action ``i`` stands for.
    :param action_space: Optional continuous action space the actions live in: used to check the action set
        (shape, bounds) and to scale the metric.
    :param normalize: Whether to divide each dimension by its range (needs ``action_space`` with finite bounds).
    :param name: Optional name, recorded in dataset metadata.
    """

    def __init__(
        self,
        actions: Any,
        action_space: Optional[spaces.Box] = None,
        normalize: bool = True,
        name: Optional[str] = None,
    ) -> None:
        self.actions = _as_float_matrix(actions, "actions")
        self.name = name or f"nearest-{len(self.actions)}"
        self.action_space = action_space
        self.scale = np.ones(self.actions.shape[1], dtype=np.float64)
        if action_space is not None:
            self.check_action_space(action_space)
            if normalize:
                span = np.asarray(action_space.high, dtype=np.float64).reshape(-1) - np.asarray(
                    action_space.low, dtype=np.float64
                ).reshape(-1)
                if not np.all(np.isfinite(span)) or np.any(span <= 0):
                    raise ValueError(f"normalize=True needs an action space with finite, non-empty bounds, got {action_space}")
                self.scale = span

    @property
    def n(self) -> int:
        """Number of discrete actions."""
        return int(self.actions.shape[0])

    def check_action_space(self, action_space: gym.Space) -> None:
        """
        Check that this action set belongs to ``action_space``.

        :param action_space: The expert's (continuous) action space.
        :raises ValueError: If it is not a 1-d ``Box`` of the set's dimension, or an action is out of bounds.
        """
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(
                f"discretizer {self.name!r} maps 1-d continuous (Box) actions; the action space is {action_space}"
            )
        if action_space.shape[0] != self.actions.shape[1]:
            raise ValueError(
                f"discretizer {self.name!r} has {self.actions.shape[1]}-dimensional actions but the action space "
                f"{action_space} is {action_space.shape[0]}-dimensional"
            )
        low, high = np.asarray(action_space.low, np.float64), np.asarray(action_space.high, np.float64)
        outside = np.any((self.actions < low - 1e-6) | (self.actions > high + 1e-6), axis=1)
        if np.any(outside):
            raise ValueError(
                f"discretizer {self.name!r}: actions {np.flatnonzero(outside).tolist()} lie outside the action space "
                f"{action_space}"
            )

    def distances(self, continuous_actions: Any) -> np.ndarray:
        """
        Scaled distance from each continuous action to each discrete action.

        :param continuous_actions: Shape ``(T, d)`` (or ``(d,)`` for one action).
        :return: Shape ``(T, n)``.
        """
        batch = np.asarray(continuous_actions, dtype=np.float64)
        if batch.ndim == 1:
            batch = batch[None, :]
        if batch.ndim != 2 or batch.shape[1] != self.actions.shape[1]:
            raise ValueError(
                f"discretizer {self.name!r} expects actions of shape (T, {self.actions.shape[1]}), "
                f"got {np.shape(continuous_actions)}"
            )
        diff = (batch[:, None, :] - self.actions[None, :, :]) / self.scale
        return np.sqrt(np.einsum("tnd,tnd->tn", diff, diff))

    def map(self, continuous_actions: Any) -> Tuple[np.ndarray, np.ndarray]:
        """
        Nearest discrete action of each continuous action (vectorised over the batch).

        :param continuous_actions: Shape ``(T, d)``.
        :return: The discrete indices (int64, shape ``(T,)``) and the distance to the chosen action (``(T,)``).
        """
        dist = self.distances(continuous_actions)
        index = np.argmin(dist, axis=1)
        return index.astype(np.int64), dist[np.arange(len(index)), index]

    def __call__(self, continuous_action: Any) -> int:
        """
        Nearest discrete action of one continuous action.

        :param continuous_action: Shape ``(d,)``.
        :return: Its index.
        """
        return int(self.map(np.asarray(continuous_action).reshape(1, -1))[0][0])

    def continuous_action(self, index: int) -> np.ndarray:
        """
        The continuous action that discrete action ``index`` stands for.

        :param index: Discrete action.
        :return: Shape ``(d,)``, in the action space's dtype when one was given (float32 otherwise).
        """
        dtype = self.action_space.dtype if self.action_space is not None else np.float32
        return self.actions[int(index)].astype(dtype)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, n={self.n})"


class DiscreteActionWrapper(gym.ActionWrapper):
    """
    Let an agent act with ``Discrete(n)`` actions in a continuous environment: action ``i`` is sent as
    ``actions[i]``. With a :class:`NearestActionDiscretizer`'s set this is exactly the action set the
    relabelled demonstrations use.

    :param env: Environment with a 1-d ``Box`` action space.
    :param actions: ``(n, d)`` array of continuous actions, a :class:`NearestActionDiscretizer`, or the name of
        a registered set (see :func:`get_discretizer`).
    """

    def __init__(self, env: gym.Env, actions: Union[str, NearestActionDiscretizer, Any]) -> None:
        super().__init__(env)
        if isinstance(actions, str):
            actions = get_discretizer(actions, env.action_space)
        elif not isinstance(actions, NearestActionDiscretizer):
            actions = NearestActionDiscretizer(actions, env.action_space)  # type: ignore[arg-type]
        else:
            actions.check_action_space(env.action_space)
        self.discretizer = actions
        self._table = actions.actions.astype(env.action_space.dtype)
        self.action_space = spaces.Discrete(actions.n)

    def action(self, action: Any) -> np.ndarray:
        """
        :param action: Discrete action index.
        :return: The continuous action it stands for.
        """
        return self._table[int(action)].copy()


_NAMED_SETS: Dict[str, Tuple[np.ndarray, str]] = {
    "lunar-lander-4": (LUNAR_LANDER_ACTIONS, "LunarLander continuous -> the 4 discrete LunarLander actions"),
    "car-racing-5": (CAR_RACING_ACTIONS, "CarRacing -> no-op, left, right, gas, brake (gymnasium's discrete CarRacing)"),
    "car-racing-4": (CAR_RACING_4_ACTIONS, "CarRacing -> left, right, gas, brake (the paper's 4 actions)"),
}
DISCRETIZER_NAMES: Tuple[str, ...] = tuple(_NAMED_SETS)
"""Names accepted by :func:`get_discretizer` (and by ``sb3-forger collect-demos --discretize``)."""


def get_discretizer(name: str, action_space: Optional[gym.Space] = None) -> NearestActionDiscretizer:
    """
    A registered nearest-action discretizer.

    - ``"lunar-lander-4"``: :data:`LUNAR_LANDER_ACTIONS` (LunarLander with ``continuous=True``, ``Box(2)``);
    - ``"car-racing-5"``: :data:`CAR_RACING_ACTIONS` (CarRacing, ``Box(3)``);
    - ``"car-racing-4"``: :data:`CAR_RACING_4_ACTIONS` (CarRacing, ``Box(3)``).

    :param name: One of :data:`DISCRETIZER_NAMES`.
    :param action_space: The expert's action space: checked against the set (a mismatch raises ``ValueError``)
        and used to scale the metric.
    :return: The discretizer.
    """
    if name not in _NAMED_SETS:
        raise ValueError(f"Unknown discretizer {name!r}: choose one of {', '.join(DISCRETIZER_NAMES)}")
    return NearestActionDiscretizer(_NAMED_SETS[name][0], action_space, name=name)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------------
# Relabelling recorded episodes
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class RelabelStats:
    """
    How much a nearest-action relabelling lost.

    :param n_transitions: Number of relabelled actions.
    :param mean_distance: Mean (scaled) distance from the expert's action to the chosen discrete action.
    :param max_distance: Largest such distance.
    :param exact_fraction: Share of actions that were (within ``1e-6``) one of the discrete actions.
    :param counts: How often each discrete action was chosen.
    """

    n_transitions: int
    mean_distance: float
    max_distance: float
    exact_fraction: float
    counts: List[int]

    def to_dict(self) -> Dict[str, Any]:
        """:return: The statistics as a JSON-serialisable dict."""
        return dataclasses.asdict(self)


def relabel_episode(episode: Episode, discretizer: NearestActionDiscretizer) -> Tuple[Episode, np.ndarray]:
    """
    Replace an episode's continuous actions by the nearest discrete ones.

    Observations, rewards, termination and infos are kept unchanged (``acts[t]`` still pairs with ``obs[t]``);
    the rewards are those the *continuous* actions obtained.

    :param episode: Episode with continuous actions, shape ``(T, d)``.
    :param discretizer: The mapping.
    :return: The relabelled episode (acts int64, shape ``(T,)``) and the per-step distances ``(T,)``.
    """
    if len(episode) == 0:
        return Episode(episode.obs, np.zeros(0, np.int64), episode.rews, episode.terminated, episode.infos), np.zeros(0)
    index, dist = discretizer.map(episode.acts.reshape(len(episode), -1))
    relabelled = Episode(
        obs=episode.obs,
        acts=index,
        rews=episode.rews,
        terminated=episode.terminated,
        infos=None if episode.infos is None else list(episode.infos),
    )
    return relabelled, dist


def relabel_episodes(episodes: Sequence[Episode], discretizer: NearestActionDiscretizer) -> Tuple[List[Episode], RelabelStats]:
    """
    Relabel every episode (see :func:`relabel_episode`) and summarise the loss of the mapping.

    :param episodes: Episodes with continuous actions.
    :param discretizer: The mapping.
    :return: The relabelled episodes and the :class:`RelabelStats` over all their steps.
    """
    out: List[Episode] = []
    all_dist: List[np.ndarray] = []
    counts = np.zeros(discretizer.n, dtype=np.int64)
    for episode in episodes:
        relabelled, dist = relabel_episode(episode, discretizer)
        out.append(relabelled)
        all_dist.append(dist)
        counts += np.bincount(relabelled.acts, minlength=discretizer.n)
    dist = np.concatenate(all_dist) if all_dist else np.zeros(0)
    stats = RelabelStats(
        n_transitions=int(dist.size),
        mean_distance=float(dist.mean()) if dist.size else 0.0,
        max_distance=float(dist.max()) if dist.size else 0.0,
        exact_fraction=float(np.mean(dist <= 1e-6)) if dist.size else 1.0,
        counts=counts.tolist(),
    )
    return out, stats


# ----------------------------------------------------------------------------------------------------------------
# Frame-skip discretization of MineRL-style dict actions
# ----------------------------------------------------------------------------------------------------------------

MINERL_ACTION_TABLE: Tuple[Dict[str, Any], ...] = (
    {"attack": 1},
    {"forward": 1},
    {"forward": 1, "jump": 1},
    {"camera": (-10.0, 0.0)},
    {"camera": (10.0, 0.0)},
    {"camera": (0.0, -10.0)},
    {"camera": (0.0, 10.0)},
    {"back": 1},
    {"left": 1},
    {"right": 1},
)
"""
A 10-action MineRL agent table: attack, forward, forward+jump, camera pitch -/+ 10 degrees, camera yaw -/+ 10
degrees, back, left, right. Keys that an entry does not name are 0 (camera ``(0, 0)``).
"""

MOVEMENT_KEYS: Tuple[str, ...] = ("forward", "back", "left", "right")
MINERL_NEUTRAL_VALUES: Dict[str, Any] = dict.fromkeys(("place", "craft", "nearbyCraft", "nearbySmelt", "equip"), "none")
"""Value of MineRL's enum keys when nothing is done (the value an agent action that does not name them stands for)."""


@dataclasses.dataclass
class FrameSkipResult:
    """
    Output of :meth:`FrameSkipDiscretizer.map`.

    :param acts: Agent action index of each window, int64 ``(W,)``.
    :param starts: First frame of each window, ``(W,)``: the observation the agent action pairs with.
    :param aggregated: The aggregated dict action of each window (camera summed, other keys most frequent).
    :param camera_error: Per window, the norm of (summed camera - the chosen action's camera), in degrees.
    :param key_mismatch: Per window, the share of non-camera keys whose aggregated value the chosen action
        does not reproduce.
    """

    acts: np.ndarray
    starts: np.ndarray
    aggregated: Dict[str, np.ndarray]
    camera_error: np.ndarray
    key_mismatch: np.ndarray

    def stats(self) -> Dict[str, float]:
        """:return: Mean / max camera error and mean key mismatch, JSON-serialisable."""
        n = len(self.acts)
        return {
            "n_windows": int(n),
            "camera_error_mean": float(self.camera_error.mean()) if n else 0.0,
            "camera_error_max": float(self.camera_error.max()) if n else 0.0,
            "key_mismatch_mean": float(self.key_mismatch.mean()) if n else 0.0,
        }


def _most_frequent(window: np.ndarray) -> Any:
    """Most frequent value of a 1-d window; ties go to the value that occurs first in the window."""
    values, first_index, counts = np.unique(window, return_index=True, return_counts=True)
    best = counts == counts.max()
    return values[best][np.argmin(first_index[best])]


class FrameSkipDiscretizer:
    """
    Frame-skip discretization of hybrid dict actions in the MineRL style.

    The recorded actions are a dict of per-frame arrays (leading dimension ``T``): ``camera`` is ``Box(2)``
    (pitch, yaw deltas in degrees), button keys (``attack``, ``jump``, ``forward``, ...) are 0/1 and enum keys
    (``place``, ``craft``, ... as ints or strings) take one of a few values. Frames are cut into consecutive
    windows of ``k`` frames (the last one may be shorter). In each window the camera deltas are **summed** and
    every other key takes its **most frequent** value (ties: the value that occurs first in the window).

    The aggregated action is then mapped to one entry of the agent's ``action_table`` (a sequence of dicts; keys an
    entry does not name are 0, camera ``(0, 0)``) by priority:

    1. **camera**: if ``max(|summed camera|) >= camera_threshold``, the camera entry whose camera vector is most
       aligned with it (largest cosine; ties to the lowest index);
    2. **jump**: else if ``jump`` is pressed, the entry with ``jump`` that agrees with most other keys;
    3. **movement**: else the first pressed of ``forward, back, left, right``: the entry with that key (and no jump)
       that agrees with most other keys;
    4. **attack**: else if ``attack`` is pressed, the entry with ``attack``;
    5. else ``default`` (an entry index).

    A stage whose key has no entry in the table is skipped. Enum keys are not part of the priority (MineRL's
    craft / place actions are attached to subgoals separately); their mismatch is still reported.

    MineRL itself cannot be installed here (it needs Java 8 and a Gradle build that downloads Minecraft), so this
    class is tested on synthetic dict actions shaped like MineRL's.

    :param action_table: The agent's actions, e.g. :data:`MINERL_ACTION_TABLE`.
    :param k: Frames per window (the paper uses 4).
    :param camera_threshold: Smallest absolute summed camera delta (degrees, either axis) that counts as a camera
        action.
    :param default: Entry chosen when nothing is pressed (defaults to the entry with ``attack`` if any, else 0).
    :param neutral_values: Value a key stands for in entries that do not name it (default 0; MineRL's enum keys
        ``place``, ``craft``, ... default to ``"none"``).
    """

    def __init__(
        self,
        action_table: Sequence[Mapping] = MINERL_ACTION_TABLE,
        k: int = 4,
        camera_threshold: float = 5.0,
        default: Optional[int] = None,
        neutral_values: Optional[Mapping[str, Any]] = None,
    ) -> None:
        if int(k) < 1:
            raise ValueError(f"k must be a positive number of frames, got {k}")
        if not action_table:
            raise ValueError("action_table must name at least one agent action")
        self.action_table = [dict(entry) for entry in action_table]
        self.k = int(k)
        self.camera_threshold = float(camera_threshold)
        self.keys = sorted({key for entry in self.action_table for key in entry if key != "camera"})
        self._camera = np.array(
            [np.asarray(entry.get("camera", (0.0, 0.0)), dtype=np.float64).reshape(2) for entry in self.action_table]
        )
        self._camera_entries = np.flatnonzero(np.abs(self._camera).max(axis=1) > 0)
        if default is None:
            with_attack = [i for i, entry in enumerate(self.action_table) if entry.get("attack", 0)]
            default = with_attack[0] if with_attack else 0
        if not 0 <= int(default) < len(self.action_table):
            raise ValueError(f"default={default} is not an index of the {len(self.action_table)}-entry action table")
        self.default = int(default)
        self.neutral_values = dict(MINERL_NEUTRAL_VALUES if neutral_values is None else neutral_values)

    def _value(self, index: int, key: str) -> Any:
        """Value of ``key`` in agent action ``index``."""
        return self.action_table[index].get(key, self.neutral_values.get(key, 0))

    @property
    def n(self) -> int:
        """Number of agent actions."""
        return len(self.action_table)

    def aggregate(self, actions: Mapping) -> Tuple[Dict[str, np.ndarray], np.ndarray]:
        """
        Aggregate per-frame dict actions over windows of ``k`` frames.

        :param actions: Dict of arrays with leading dimension ``T``; ``camera`` has shape ``(T, 2)``.
        :return: The aggregated actions (dict of ``(W, ...)`` arrays) and the first frame of each window.
        """
        if not isinstance(actions, Mapping) or not actions:
            raise ValueError("actions must be a non-empty dict of per-frame arrays (MineRL-style dict actions)")
        arrays = {str(key): np.asarray(value) for key, value in actions.items()}
        lengths = {key: (value.shape[0] if value.ndim else -1) for key, value in arrays.items()}
        if len(set(lengths.values())) != 1 or -1 in lengths.values():
            raise ValueError(f"every action key needs the same number of frames, got {lengths}")
        if "camera" in arrays and arrays["camera"].shape[1:] != (2,):
            raise ValueError(f"actions['camera'] must have shape (T, 2), got {arrays['camera'].shape}")
        n_frames = next(iter(lengths.values()))
        starts = np.arange(0, n_frames, self.k, dtype=np.int64)
        aggregated: Dict[str, np.ndarray] = {}
        for key, value in arrays.items():
            if key == "camera":
                aggregated[key] = np.add.reduceat(value.astype(np.float64), starts, axis=0) if n_frames else np.zeros((0, 2))
            else:
                aggregated[key] = np.array([_most_frequent(value[s : s + self.k]) for s in starts], dtype=value.dtype)
        return aggregated, starts

    def _pressed(self, aggregated: Dict[str, np.ndarray], key: str, w: int) -> bool:
        value = aggregated.get(key)
        return value is not None and bool(np.asarray(value[w]).astype(bool))

    def _best_match(self, candidates: List[int], aggregated: Dict[str, np.ndarray], w: int) -> int:
        """Candidate agreeing with the aggregated action on most non-camera keys (ties to the lowest index)."""

        def agreement(i: int) -> int:
            return sum(
                int(np.asarray(self._value(i, key)) == np.asarray(aggregated[key][w]))
                for key in self.keys
                if key in aggregated
            )

        return max(candidates, key=lambda i: (agreement(i), -i))

    def _choose(self, aggregated: Dict[str, np.ndarray], w: int) -> int:
        camera = aggregated["camera"][w] if "camera" in aggregated else np.zeros(2)
        if len(self._camera_entries) and np.abs(camera).max() >= self.camera_threshold:
            table = self._camera[self._camera_entries]
            cosine = table @ camera / (np.linalg.norm(table, axis=1) * np.linalg.norm(camera))
            return int(self._camera_entries[np.argmax(cosine)])
        jump_entries = [i for i, entry in enumerate(self.action_table) if entry.get("jump", 0)]
        if jump_entries and self._pressed(aggregated, "jump", w):
            return self._best_match(jump_entries, aggregated, w)
        for key in MOVEMENT_KEYS:
            if not self._pressed(aggregated, key, w):
                continue
            entries = [i for i, entry in enumerate(self.action_table) if entry.get(key, 0) and not entry.get("jump", 0)]
            entries = entries or [i for i, entry in enumerate(self.action_table) if entry.get(key, 0)]
            if entries:
                return self._best_match(entries, aggregated, w)
        attack_entries = [i for i, entry in enumerate(self.action_table) if entry.get("attack", 0)]
        if attack_entries and self._pressed(aggregated, "attack", w):
            return self._best_match(attack_entries, aggregated, w)
        return self.default

    def map(self, actions: Mapping) -> FrameSkipResult:
        """
        Aggregate and map per-frame dict actions to agent actions.

        :param actions: Dict of arrays with leading dimension ``T`` (see :meth:`aggregate`).
        :return: A :class:`FrameSkipResult` with ``ceil(T / k)`` windows.
        """
        aggregated, starts = self.aggregate(actions)
        n_windows = len(starts)
        acts = np.array([self._choose(aggregated, w) for w in range(n_windows)], dtype=np.int64)
        camera = aggregated.get("camera", np.zeros((n_windows, 2)))
        camera_error = np.linalg.norm(camera - self._camera[acts], axis=1) if n_windows else np.zeros(0)
        other = [key for key in aggregated if key != "camera"]
        mismatch = np.zeros(n_windows)
        if other and n_windows:
            for key in other:
                chosen = np.array([self._value(int(a), key) for a in acts])
                mismatch += np.asarray(chosen != aggregated[key], dtype=np.float64)
            mismatch /= len(other)
        return FrameSkipResult(
            acts=acts, starts=starts, aggregated=aggregated, camera_error=camera_error, key_mismatch=mismatch
        )

    def relabel(self, obs: Any, actions: Mapping, rews: Any, terminated: bool) -> Tuple[Episode, FrameSkipResult]:
        """
        Turn a per-frame recording into an aligned agent-level :class:`Episode`.

        The agent observes the first frame of each window and its reward is the sum of the window's rewards;
        the final observation is kept, so the episode has ``W + 1`` observations for ``W`` windows.

        :param obs: ``T + 1`` per-frame observations (an array or a dict of arrays).
        :param actions: ``T`` per-frame dict actions.
        :param rews: ``T`` per-frame rewards.
        :param terminated: Whether the recording ended in a true termination.
        :return: The episode and the mapping's :class:`FrameSkipResult`.
        """
        result = self.map(actions)
        rews = np.asarray(rews, dtype=np.float64)
        n_frames = len(rews)
        n_action_frames = len(np.asarray(next(iter(actions.values()))))
        if n_action_frames != n_frames:
            raise ValueError(f"rews has {n_frames} entries for {n_action_frames} action frames: expected one reward per frame")
        index = np.append(result.starts, n_frames)

        def pick(array: np.ndarray) -> np.ndarray:
            array = np.asarray(array)
            if array.shape[0] != n_frames + 1:
                raise ValueError(f"obs has {array.shape[0]} entries for {n_frames} frames (expected {n_frames + 1})")
            return array[index]

        new_obs = {key: pick(value) for key, value in obs.items()} if isinstance(obs, Mapping) else pick(obs)
        window_rews = np.add.reduceat(rews, result.starts) if n_frames else np.zeros(0)
        episode = Episode(obs=new_obs, acts=result.acts, rews=window_rews.astype(np.float32), terminated=terminated)
        return episode, result
