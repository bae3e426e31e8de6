"""
The :class:`Episode` type of a demonstration dataset, the conversion of trajectory-like objects to it, and a
dataset's summary statistics.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np

ObsType = Union[np.ndarray, Dict[str, np.ndarray]]

TRUNCATION_KEY = "TimeLimit.truncated"

_ALIGNMENT_HINT = (
    "obs must have T+1 entries for T actions; the last observation is the one after the final action; "
    "a dataset built by concatenating per-step obs and act arrays pairs actions with the wrong observation"
)


@dataclasses.dataclass
class Episode:
    """
    One demonstration episode, aligned: ``obs[t]`` is the observation in which ``acts[t]`` was taken,
    ``rews[t]`` its reward; ``obs`` has one more entry than ``acts`` (``obs[T]`` is the final observation).

    :param obs: Observations, shape ``(T+1, *obs_shape)``, or a dict of such arrays for ``Dict`` spaces.
    :param acts: Actions, shape ``(T,)`` (int64) for ``Discrete`` action spaces, ``(T, *act_shape)`` otherwise.
    :param rews: Rewards, shape ``(T,)``, float32.
    :param terminated: ``True`` only when the episode ended in a true terminal state. ``False`` for a time-limit
        truncation or a recording that was cut: the value of the last state is then bootstrapped.
    :param infos: Optional per-step info dicts (length ``T``), kept as given (they may carry inventories etc.).
    """

    obs: ObsType
    acts: np.ndarray
    rews: np.ndarray
    terminated: bool
    infos: Optional[Sequence[dict]] = None

    def __post_init__(self) -> None:
        self.obs = _as_obs(self.obs)
        self.acts = np.asarray(self.acts)
        self.rews = np.asarray(self.rews)
        self.terminated = bool(self.terminated)

    def __len__(self) -> int:
        """Number of transitions ``T`` (the number of actions)."""
        return int(self.acts.shape[0]) if self.acts.ndim > 0 else 0

    @property
    def episode_return(self) -> float:
        """Undiscounted sum of the rewards."""
        return float(np.sum(self.rews, dtype=np.float64))

    def steps(self, start: int, stop: int) -> "Episode":
        """
        Steps ``start .. stop-1`` as an episode of their own: ``obs[start : stop+1]`` (the observation after the
        last step included), ``acts``, ``rews`` and ``infos[start:stop]``. It is ``terminated`` only when it runs to
        the end of this episode and this episode terminated; anywhere else its end is a cut.

        :param start: First step.
        :param stop: One past the last step (``0 <= start < stop <= len(self)``).
        :return: The piece.
        """
        if not 0 <= start < stop <= len(self):
            raise ValueError(
                f"steps({start}, {stop}) of an episode of {len(self)} steps: need 0 <= start < stop <= {len(self)}"
            )
        if isinstance(self.obs, dict):
            obs: ObsType = {key: value[start : stop + 1] for key, value in self.obs.items()}
        else:
            obs = self.obs[start : stop + 1]
        return Episode(
            obs=obs,
            acts=self.acts[start:stop],
            rews=self.rews[start:stop],
            terminated=self.terminated and stop == len(self),
            infos=None if self.infos is None else list(self.infos[start:stop]),
        )


# ----------------------------------------------------------------------------------------------------------------
# Conversion helpers
# ----------------------------------------------------------------------------------------------------------------


def _as_obs(obs: Any) -> ObsType:
    """Observations as an array, or as a dict of arrays (dicts, imitation's ``DictObs`` and look-alikes)."""
    if isinstance(obs, np.ndarray):
        return obs
    if isinstance(obs, Mapping):
        return {str(key): np.asarray(value) for key, value in obs.items()}
    unwrap = getattr(obs, "unwrap", None)  # imitation.data.types.DictObs
    if callable(unwrap) and hasattr(obs, "keys"):
        return {str(key): np.asarray(value) for key, value in unwrap().items()}
    return np.asarray(obs)


def _obs_rows(obs: ObsType) -> Dict[str, int]:
    """Number of rows of each observation array, keyed by its field suffix (``""`` for plain arrays)."""
    if isinstance(obs, dict):
        return {f"[{key!r}]": (int(value.shape[0]) if value.ndim > 0 else 0) for key, value in obs.items()}
    return {"": int(obs.shape[0]) if obs.ndim > 0 else 0}


def _last_info(infos: Optional[Sequence[dict]]) -> Optional[dict]:
    if infos is None or len(infos) == 0:
        return None
    info = infos[len(infos) - 1]
    return info if isinstance(info, Mapping) else None


def _terminated_from(terminal: bool, infos: Optional[Sequence[dict]]) -> bool:
    """
    A true termination flag from imitation's ``terminal`` (which is also ``True`` for time-limit truncations).

    The last info's ``"TimeLimit.truncated"`` (set by Stable-Baselines3's VecEnvs and by :func:`collect_episodes`)
    marks a truncation. Without it, ``terminal=True`` is taken as a true termination.
    """
    if not terminal:
        return False
    info = _last_info(infos)
    return not (info is not None and bool(info.get(TRUNCATION_KEY, False)))


def as_episode(item: Any, index: int, name: str = "demonstrations") -> Episode:
    """Convert an :class:`Episode` or a trajectory-like object (duck typed) into an :class:`Episode`."""
    field = f"{name}[{index}]"
    if isinstance(item, Episode):
        return item
    missing = [attribute for attribute in ("obs", "acts") if not hasattr(item, attribute)]
    if missing:
        raise ValueError(
            f"{field} ({type(item).__name__}) has no {' / '.join(missing)}: expected an Episode or a trajectory "
            "with obs (T+1), acts (T), rews (T) and terminal, such as imitation's TrajectoryWithRew"
        )
    if getattr(item, "rews", None) is None:
        raise ValueError(
            f"{field}.rews is missing: {type(item).__name__} has no rewards (imitation's plain Trajectory); "
            "ForgER needs environment rewards, record demonstrations as TrajectoryWithRew (e.g. with "
            "imitation.data.rollout.rollout) or build Episode objects with rews"
        )
    infos = getattr(item, "infos", None)
    if hasattr(item, "terminated"):
        terminated = bool(item.terminated)
    else:
        terminated = _terminated_from(bool(getattr(item, "terminal", True)), infos)
    rews = np.asarray(item.rews)
    if np.issubdtype(rews.dtype, np.number) or rews.dtype == np.bool_:
        rews = rews.astype(np.float32, copy=False)
    return Episode(obs=item.obs, acts=item.acts, rews=rews, terminated=terminated, infos=infos)


def check_alignment(episode: Episode, index: int, name: str = "demonstrations") -> None:
    """Structural checks that need no spaces: lengths of obs, acts, rews and infos."""
    field = f"{name}[{index}]"
    if episode.acts.ndim == 0:
        raise ValueError(f"{field}.acts is a scalar: expected an array with one action per step, shape (T, ...)")
    n_acts = len(episode)
    if isinstance(episode.obs, dict) and not episode.obs:
        raise ValueError(f"{field}.obs is an empty dict: expected one array per key of the Dict observation space")
    for suffix, n_obs in _obs_rows(episode.obs).items():
        if n_obs != n_acts + 1:
            raise ValueError(
                f"{field}.obs{suffix} has {n_obs} entries for {n_acts} actions (expected {n_acts + 1}): {_ALIGNMENT_HINT}"
            )
    if episode.rews.shape != (n_acts,):
        raise ValueError(
            f"{field}.rews has shape {episode.rews.shape} but there are {n_acts} actions: "
            f"expected shape ({n_acts},), one reward per action (rews[t] follows acts[t])"
        )
    if episode.infos is not None and len(episode.infos) != n_acts:
        raise ValueError(
            f"{field}.infos has {len(episode.infos)} entries for {n_acts} actions: expected one info dict per action, "
            "or infos=None"
        )


def demonstrations_summary(episodes: Sequence[Any]) -> Dict[str, float]:
    """
    Summary statistics of a demonstration dataset.

    :param episodes: Episodes or trajectory-like objects (see :func:`load_demonstrations`).
    :return: ``n_episodes``, ``n_transitions``, ``n_terminated`` (episodes that ended in a true termination),
        ``length_mean`` and ``return_mean`` / ``return_std`` / ``return_min`` / ``return_max`` over episodes
        (undiscounted; NaN for an empty dataset).
    """
    converted = [as_episode(episode, i) for i, episode in enumerate(episodes)]
    returns = np.array([episode.episode_return for episode in converted], dtype=np.float64)
    lengths = np.array([len(episode) for episode in converted], dtype=np.float64)
    empty = len(converted) == 0
    return {
        "n_episodes": float(len(converted)),
        "n_transitions": float(lengths.sum()),
        "n_terminated": float(sum(episode.terminated for episode in converted)),
        "length_mean": float("nan") if empty else float(lengths.mean()),
        "return_mean": float("nan") if empty else float(returns.mean()),
        "return_std": float("nan") if empty else float(returns.std()),
        "return_min": float("nan") if empty else float(returns.min()),
        "return_max": float("nan") if empty else float(returns.max()),
    }
