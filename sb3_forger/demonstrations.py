"""
Demonstration datasets: loading, saving, validation and collection.

A demonstration dataset is a list of :class:`Episode`. Each episode is *aligned*: ``obs[t]`` is the observation
in which ``acts[t]`` was taken and ``rews[t]`` is the reward that followed, so ``obs`` has one more entry than
``acts`` (``obs[T]`` is the observation after the last action). This is the layout of imitation's
``TrajectoryWithRew``, which can be used directly.

``imitation`` is an optional dependency: it is imported only when reading a folder written by
``imitation.data.serialize.save`` (``pip install sb3-forger[demos]``).
"""

import dataclasses
import importlib.util
import json
import os
import sys
import tempfile
import warnings
from collections.abc import Mapping
from typing import Any, BinaryIO, Callable, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "Episode",
    "collect_episodes",
    "demonstrations_summary",
    "load_demonstrations",
    "save_demonstrations_npz",
    "validate_demonstrations",
]

ObsType = Union[np.ndarray, Dict[str, np.ndarray]]
PathType = Union[str, bytes, "os.PathLike[str]"]

NPZ_FORMAT = "sb3_forger.demonstrations.npz/1"
"""Value of the ``format`` entry of the files written by :func:`save_demonstrations_npz`."""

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


def _as_episode(item: Any, index: int, name: str = "demonstrations") -> Episode:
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


def _check_alignment(episode: Episode, index: int, name: str = "demonstrations") -> None:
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


# ----------------------------------------------------------------------------------------------------------------
# Loading and saving
# ----------------------------------------------------------------------------------------------------------------


def _import_imitation_serialize() -> Any:
    try:
        from imitation.data import serialize
    except ImportError as err:
        if importlib.util.find_spec("imitation") is None:
            raise ImportError(
                "Reading an imitation dataset folder needs the imitation package: "
                "pip install imitation (or pip install sb3-forger[demos])"
            ) from err
        raise ImportError(
            f"imitation is installed but `imitation.data.serialize` failed to import ({err}); "
            "with numpy<2, pyarrow>=23 is a known cause: pip install 'pyarrow<23'"
        ) from err
    return serialize


def _split_points(lengths: np.ndarray) -> np.ndarray:
    return np.cumsum(lengths)[:-1]


def _load_npz(path: str, name: str) -> List[Episode]:
    with np.load(path, allow_pickle=False) as data:
        keys = set(data.files)
        if "format" not in keys or "lengths" not in keys:
            if "indices" in keys:  # imitation's legacy .npz format
                return _load_imitation(path, name)
            raise ValueError(
                f"{path} is not a demonstrations file written by save_demonstrations_npz "
                f"(entries: {sorted(keys)}); expected entries format, obs (or obs/<key>), acts, rews, lengths, terminated"
            )
        file_format = str(data["format"])
        if file_format != NPZ_FORMAT:
            raise ValueError(f"{path}: unsupported demonstrations format {file_format!r} (this version reads {NPZ_FORMAT!r})")
        lengths = data["lengths"].astype(np.int64)
        terminated = data["terminated"].astype(bool)
        acts = data["acts"]
        rews = data["rews"]
        obs_keys = sorted(key[len("obs/") :] for key in keys if key.startswith("obs/"))
        obs: ObsType = {key: data[f"obs/{key}"] for key in obs_keys} if obs_keys else data["obs"]
        infos_json = data["infos"] if "infos" in keys else None

    n_episodes, n_steps = len(lengths), int(lengths.sum())
    if lengths.ndim != 1 or np.any(lengths < 0):
        raise ValueError(f"{path}: lengths must be a 1-d array of non-negative episode lengths")
    if terminated.shape != (n_episodes,):
        raise ValueError(f"{path}: terminated has shape {terminated.shape}, expected ({n_episodes},) (one flag per episode)")
    for name, array in (("acts", acts), ("rews", rews)):
        if len(array) != n_steps:
            raise ValueError(f"{path}: {name} has {len(array)} rows but lengths sum to {n_steps}")
    for suffix, rows in _obs_rows(_as_obs(obs)).items():
        if rows != n_steps + n_episodes:
            raise ValueError(
                f"{path}: obs{suffix} has {rows} rows, expected sum(lengths) + n_episodes = {n_steps + n_episodes} "
                "(each episode stores T+1 observations)"
            )
    if infos_json is not None and len(infos_json) != n_steps:
        raise ValueError(f"{path}: infos has {len(infos_json)} entries but lengths sum to {n_steps}")

    step_splits = _split_points(lengths)
    obs_splits = _split_points(lengths + 1)
    acts_parts = np.split(acts, step_splits)
    rews_parts = np.split(rews, step_splits)
    if isinstance(obs, dict):
        per_key = {key: np.split(value, obs_splits) for key, value in obs.items()}
        obs_parts: List[ObsType] = [{key: parts[i] for key, parts in per_key.items()} for i in range(n_episodes)]
    else:
        obs_parts = list(np.split(obs, obs_splits))
    infos_parts: List[Optional[List[dict]]] = [None] * n_episodes
    if infos_json is not None:
        infos_parts = [[json.loads(str(s)) for s in part] for part in np.split(infos_json, step_splits)]
    return [
        Episode(obs=obs_parts[i], acts=acts_parts[i], rews=rews_parts[i], terminated=bool(terminated[i]), infos=infos_parts[i])
        for i in range(n_episodes)
    ]


def _load_imitation(path: str, name: str) -> List[Episode]:
    serialize = _import_imitation_serialize()
    trajectories = serialize.load(path)
    return [_as_episode(trajectories[i], i, name) for i in range(len(trajectories))]


def load_demonstrations(source: Union[PathType, Sequence[Any]], name: str = "demonstrations") -> List[Episode]:
    """
    Load demonstrations as a list of aligned :class:`Episode`.

    ``source`` may be:

    - a sequence of :class:`Episode`, of imitation ``TrajectoryWithRew`` or of look-alike objects with ``obs``
      (T+1 entries, an array or a dict / imitation ``DictObs``), ``acts`` (T), ``rews`` (T), ``infos``
      (T or ``None``) and ``terminal``. A trajectory without rewards (imitation's plain ``Trajectory``) is
      rejected with a ``ValueError`` naming ``rews``;
    - a path to a folder written by ``imitation.data.serialize.save`` (needs ``pip install imitation``);
    - a path to a ``.npz`` file written by :func:`save_demonstrations_npz`.

    imitation's ``terminal`` is ``True`` for time-limit truncations too. The last info's ``"TimeLimit.truncated"``
    (recorded by Stable-Baselines3's VecEnvs, hence by ``imitation.data.rollout.rollout`` with
    ``exclude_infos=False``) tells them apart: a truncated episode gets ``terminated=False`` so that its last state
    is bootstrapped. **Without infos, ``terminal=True`` is taken as a true termination.**

    Only the alignment (``len(obs) == len(acts) + 1``, ``len(rews) == len(acts)``) is checked here; call
    :func:`validate_demonstrations` to check the data against the environment's spaces and cast it to their dtypes.

    :param source: The demonstrations, or where to read them.
    :param name: What the errors call the dataset (e.g. the argument it was given as).
    :return: The episodes, in order.
    """
    if isinstance(source, (str, bytes, os.PathLike)):
        path = os.fsdecode(source)
        if os.path.isdir(path):
            episodes = _load_imitation(path, name)
        elif os.path.exists(path):
            episodes = _load_npz(path, name)
        else:
            raise FileNotFoundError(f"No demonstrations at {path!r}: expected an imitation dataset folder or a .npz file")
    elif isinstance(source, Sequence) or (hasattr(source, "__len__") and hasattr(source, "__getitem__")):
        if isinstance(source, Episode) or hasattr(source, "acts"):
            raise TypeError("load_demonstrations expects a sequence of episodes: wrap a single episode in a list")
        episodes = [_as_episode(source[i], i, name) for i in range(len(source))]
    else:
        raise TypeError(
            f"Cannot load demonstrations from {type(source).__name__}: expected a sequence of Episode / TrajectoryWithRew, "
            "an imitation dataset folder or a .npz file"
        )
    for i, episode in enumerate(episodes):
        _check_alignment(episode, i, name)
    return episodes


def to_jsonable(value: Any, other: Optional[Callable[[Any], Any]] = None) -> Any:
    """
    Convert numpy arrays and scalars (also inside mappings, lists and tuples) to plain Python for ``json``.

    :param value: Any value.
    :param other: Applied to every value that is neither a JSON type nor a numpy one (e.g. ``repr`` for the classes
        in a configuration); by default those are left as they are.
    :return: The value with numpy types replaced by lists and Python numbers.
    """
    if isinstance(value, Mapping):
        return {str(key): to_jsonable(item, other) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(item, other) for item in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if other is None or value is None or isinstance(value, (str, int, float, bool)):
        return value
    return other(value)


def library_versions() -> Dict[str, str]:
    """
    The versions of Python and of the libraries that fix a result (stored with datasets and benchmark runs).

    :return: Package -> version, for sb3_forger, stable_baselines3, gymnasium, torch, numpy, python and, when it is
        installed, imitation.
    """
    import stable_baselines3
    import torch

    import sb3_forger

    versions = {
        "sb3_forger": sb3_forger.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }
    try:
        import imitation

        versions["imitation"] = imitation.__version__
    except ImportError:
        pass
    return versions


def save_demonstrations_npz(episodes: Sequence[Episode], path: PathType, include_infos: bool = False) -> None:
    """
    Save episodes to a single (compressed) ``.npz`` file, readable with :func:`load_demonstrations`.

    The file holds, for ``n`` episodes of lengths ``T_i``:

    - ``format``: the string ``"sb3_forger.demonstrations.npz/1"``;
    - ``obs``: all observations, concatenated episode after episode, ``sum(T_i + 1)`` rows (each episode keeps its
      final observation). Dict observations are stored as one entry ``obs/<key>`` per key instead;
    - ``acts``: all actions, ``sum(T_i)`` rows;
    - ``rews``: all rewards, ``sum(T_i)`` float32;
    - ``lengths``: ``T_i`` (int64, one per episode);
    - ``terminated``: the :attr:`Episode.terminated` flags (bool, one per episode);
    - ``infos`` (only with ``include_infos=True``): one JSON string per step (``sum(T_i)``); numpy values become
      lists and numbers.

    Episode ``i`` spans rows ``[S_i, S_i + T_i)`` of ``acts`` / ``rews`` and ``[S_i + i, S_i + i + T_i + 1)`` of
    ``obs``, where ``S_i = T_0 + ... + T_{i-1}``. No pickled objects are stored (the file loads with
    ``allow_pickle=False``). The file is written to a temporary file in the same folder and moved into place with
    ``os.replace``: an interrupted or failed save never leaves a partial file at ``path`` (nor replaces an
    existing one).

    :param episodes: The episodes to save (trajectory-like objects are converted as in :func:`load_demonstrations`).
    :param path: Destination file, written exactly there (a ``.npz`` suffix is recommended but not added).
    :param include_infos: Whether to store the per-step infos as JSON (every episode must then have infos, and
        they must be JSON-serialisable once numpy values are converted).
    """
    episodes = [_as_episode(episode, i) for i, episode in enumerate(episodes)]
    if not episodes:
        raise ValueError("demonstrations is empty: there is nothing to save")
    for i, episode in enumerate(episodes):
        _check_alignment(episode, i)
    first_is_dict = isinstance(episodes[0].obs, dict)
    for i, episode in enumerate(episodes):
        if isinstance(episode.obs, dict) != first_is_dict:
            raise ValueError(f"demonstrations[{i}].obs: all episodes must use the same kind of observation (dict or array)")
        if first_is_dict and set(episode.obs) != set(episodes[0].obs):
            raise ValueError(
                f"demonstrations[{i}].obs has keys {sorted(episode.obs)}, demonstrations[0].obs has {sorted(episodes[0].obs)}"
            )

    arrays: Dict[str, np.ndarray] = {"format": np.array(NPZ_FORMAT)}
    try:
        if first_is_dict:
            for key in episodes[0].obs:
                if "/" in key:
                    raise ValueError(f"demonstrations[0].obs[{key!r}]: observation keys must not contain '/'")
                arrays[f"obs/{key}"] = np.concatenate([episode.obs[key] for episode in episodes])  # type: ignore[index]
        else:
            arrays["obs"] = np.concatenate([episode.obs for episode in episodes])  # type: ignore[misc]
        arrays["acts"] = np.concatenate([episode.acts for episode in episodes])
    except ValueError as err:
        if "demonstrations[" in str(err):
            raise
        raise ValueError(f"demonstrations: episodes have incompatible observation or action shapes ({err})") from err
    arrays["rews"] = np.concatenate([episode.rews for episode in episodes]).astype(np.float32)
    arrays["lengths"] = np.array([len(episode) for episode in episodes], dtype=np.int64)
    arrays["terminated"] = np.array([episode.terminated for episode in episodes], dtype=bool)
    if include_infos:
        encoded: List[str] = []
        for i, episode in enumerate(episodes):
            if episode.infos is None:
                raise ValueError(f"demonstrations[{i}].infos is None: include_infos=True needs infos for every episode")
            try:
                encoded.extend(json.dumps(to_jsonable(info)) for info in episode.infos)
            except TypeError as err:
                raise ValueError(f"demonstrations[{i}].infos cannot be stored as JSON ({err})") from err
        arrays["infos"] = np.array(encoded, dtype=np.str_)
    for name, array in arrays.items():
        if array.dtype == object:
            raise ValueError(f"demonstrations: {name} has dtype object (ragged or non-numeric data) and cannot be saved")

    write_file_atomically(path, lambda file: np.savez_compressed(file, **arrays))


def write_file_atomically(path: PathType, write: Callable[[BinaryIO], Any]) -> None:
    """
    Write a file so that readers see either the old file or the complete new one, never a partial one: ``write``
    fills a temporary file in the same folder, which is synced and then renamed over ``path``.

    :param path: The file to write (its folder is created if needed).
    :param write: Called with the temporary file, opened for binary writing.
    """
    path = os.fsdecode(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp_path = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        # mkstemp creates the file private (0600): give it the permissions a plain open() would have
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    except BaseException:
        if os.path.exists(tmp_path):
            os.remove(tmp_path)
        raise


# ----------------------------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------------------------


def _first_bad_row(bad: np.ndarray) -> int:
    """Index of the first row (time step) with a ``True`` entry."""
    return int(np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))[0])


def _check_numeric(array: np.ndarray, field: str) -> None:
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise ValueError(
            f"{field} has dtype {array.dtype}: expected numbers (a ragged list of per-step arrays of different shapes, "
            "or non-numeric values, gives an object array)"
        )


def _check_finite(array: np.ndarray, field: str) -> None:
    if np.issubdtype(array.dtype, np.inexact) and array.size:
        bad = ~np.isfinite(array)
        if bad.any():
            raise ValueError(
                f"{field} contains NaN or inf (first at step {_first_bad_row(bad)}): remove or repair those steps"
            )


def _non_integral(array: np.ndarray) -> Optional[np.ndarray]:
    """Boolean mask of non-integral entries of a float array (``None`` if the array holds integers)."""
    if not np.issubdtype(array.dtype, np.inexact) or not array.size:
        return None
    bad = array != np.round(array)
    return bad if bad.any() else None


def _expected_shape(n_rows: int, shape: Tuple[int, ...]) -> Tuple[int, ...]:
    return (n_rows, *shape)


def _check_obs_array(array: np.ndarray, space: gym.Space, field: str, n_rows: int) -> None:
    """Check one observation array (``n_rows`` time steps) against a non-Dict observation space."""
    _check_numeric(array, field)
    _check_finite(array, field)
    if isinstance(space, spaces.Box):
        expected = _expected_shape(n_rows, space.shape)
        if array.shape != expected:
            hint = ""
            if array.ndim >= 1 and int(np.prod(array.shape[1:])) == int(np.prod(space.shape)):
                hint = f" (same number of values per step: reshape to {expected})"
            raise ValueError(f"{field} has shape {array.shape}, expected {expected} for observation space {space}{hint}")
        if np.issubdtype(space.dtype, np.integer) or space.dtype == np.bool_:
            bad = _non_integral(array)
            if bad is not None:
                raise ValueError(
                    f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) but the observation space "
                    f"{space} has dtype {space.dtype}: record the raw {space.dtype} observations (e.g. undo a /255 scaling)"
                )
            if array.size and not np.issubdtype(array.dtype, np.bool_):
                info = np.iinfo(space.dtype) if space.dtype != np.bool_ else None  # type: ignore[type-var]
                low = np.maximum(space.low, info.min) if info is not None else 0
                high = np.minimum(space.high, info.max) if info is not None else 1
                bad = (array < low) | (array > high)
                if bad.any():
                    raise ValueError(
                        f"{field} has values outside the bounds of the {space.dtype} observation space {space} "
                        f"(first at step {_first_bad_row(bad)})"
                    )
    elif isinstance(space, spaces.Discrete):
        if array.shape not in ((n_rows,), (n_rows, 1)):
            raise ValueError(f"{field} has shape {array.shape}, expected ({n_rows},) for observation space {space}")
        _check_discrete_values(array, int(space.start), int(space.n), field, "observation")
    elif isinstance(space, (spaces.MultiDiscrete, spaces.MultiBinary)):
        _check_multi_space(array, space, n_rows, field, "observation")
    else:
        raise ValueError(
            f"{field}: unsupported observation space {space} (supported: Box, Discrete, MultiDiscrete, MultiBinary, Dict)"
        )


def _check_discrete_values(array: np.ndarray, start: int, n: int, field: str, what: str) -> None:
    bad = _non_integral(array)
    if bad is not None:
        if what == "action":
            raise ValueError(
                f"{field} holds continuous (non-integral) actions (first at step {_first_bad_row(bad)}) but the agent's "
                f"action space is Discrete({n}): record in the agent's action space or map them with a discretizer, "
                "e.g. a nearest-action mapping"
            )
        raise ValueError(f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) for a Discrete({n}) space")
    if array.size:
        bad = (array < start) | (array >= start + n)
        if bad.any():
            step = _first_bad_row(bad)
            raise ValueError(
                f"{field} has {what} {array.reshape(array.shape[0], -1)[step][0]} at step {step}, outside "
                f"[{start}, {start + n}) of Discrete({n}{', start=' + str(start) if start else ''}): "
                f"demonstrations must use the environment's {what} indices"
            )


def _check_multidiscrete_values(array: np.ndarray, space: spaces.MultiDiscrete, field: str, what: str) -> None:
    bad = _non_integral(array)
    if bad is not None:
        raise ValueError(
            f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) for the {what} space {space}: "
            "record in the agent's space or map them with a discretizer, e.g. a nearest-action mapping"
        )
    if array.size:
        start = np.asarray(getattr(space, "start", 0))
        bad = (array < start) | (array >= start + space.nvec)
        if bad.any():
            raise ValueError(f"{field} has {what}s outside the ranges of {space} (first at step {_first_bad_row(bad)})")


def _check_binary_values(array: np.ndarray, field: str) -> None:
    if array.size:
        bad = (array != 0) & (array != 1)
        if bad.any():
            raise ValueError(
                f"{field} has values other than 0 and 1 (first at step {_first_bad_row(bad)}) for a MultiBinary space"
            )


def _check_multi_space(array: np.ndarray, space: gym.Space, n_rows: int, field: str, what: str) -> None:
    """Shape and values of ``n_rows`` entries of a MultiDiscrete or MultiBinary ``what`` (observation/action) space."""
    expected = _expected_shape(n_rows, space.shape or ())
    if array.shape != expected:
        raise ValueError(f"{field} has shape {array.shape}, expected {expected} for {what} space {space}")
    if isinstance(space, spaces.MultiDiscrete):
        _check_multidiscrete_values(array, space, field, what)
    else:
        _check_binary_values(array, field)


def _check_obs(obs: ObsType, space: gym.Space, field: str, n_rows: int) -> None:
    if isinstance(space, spaces.Dict):
        if not isinstance(obs, dict):
            raise ValueError(
                f"{field} is a single array but the observation space is a Dict with keys {sorted(space.spaces)}: "
                "give a dict of arrays (or imitation DictObs), one per key"
            )
        missing = sorted(set(space.spaces) - set(obs))
        extra = sorted(set(obs) - set(space.spaces))
        if missing or extra:
            raise ValueError(
                f"{field} keys {sorted(obs)} do not match the observation space keys {sorted(space.spaces)} "
                f"(missing: {missing}, unexpected: {extra})"
            )
        for key, subspace in space.spaces.items():
            if isinstance(subspace, spaces.Dict):
                raise ValueError(f"{field}[{key!r}]: nested Dict observation spaces are not supported")
            _check_obs_array(obs[key], subspace, f"{field}[{key!r}]", n_rows)
    else:
        if isinstance(obs, dict):
            raise ValueError(
                f"{field} is a dict (keys {sorted(obs)}) but the observation space is {space}: demonstrations were "
                "recorded in a different environment or with a different wrapper stack"
            )
        _check_obs_array(obs, space, field, n_rows)


def _check_acts(acts: np.ndarray, space: gym.Space, field: str) -> Optional[str]:
    """Raise on invalid actions; return a description of out-of-bounds ``Box`` actions (tolerated), if any."""
    n_acts = acts.shape[0]
    if n_acts == 0:
        return None  # a zero-length episode carries no action, whatever the empty array's shape
    _check_numeric(acts, field)
    _check_finite(acts, field)
    if isinstance(space, spaces.Discrete):
        if acts.shape not in ((n_acts,), (n_acts, 1)):
            hint = ""
            if acts.ndim == 2 and acts.shape[1] == space.n:
                hint = " (one-hot or per-action scores? convert with argmax over the last axis)"
            raise ValueError(
                f"{field} has shape {acts.shape}, expected ({n_acts},) for action space {space}{hint}: "
                "record in the agent's action space or map them with a discretizer, e.g. a nearest-action mapping"
            )
        _check_discrete_values(acts, int(space.start), int(space.n), field, "action")
    elif isinstance(space, spaces.Box):
        expected = _expected_shape(n_acts, space.shape)
        if acts.shape != expected:
            raise ValueError(f"{field} has shape {acts.shape}, expected {expected} for action space {space}")
        outside = (acts < space.low) | (acts > space.high)
        if outside.any():
            return f"{field} (first at step {_first_bad_row(outside)})"
    elif isinstance(space, (spaces.MultiDiscrete, spaces.MultiBinary)):
        _check_multi_space(acts, space, n_acts, field, "action")
    else:
        raise ValueError(f"{field}: unsupported action space {space} (supported: Discrete, Box, MultiDiscrete, MultiBinary)")
    return None


def _space_dtype(space: gym.Space) -> np.dtype:
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
        return np.dtype(np.int64)
    return np.dtype(space.dtype)


def _cast_obs(obs: ObsType, space: gym.Space) -> ObsType:
    if isinstance(space, spaces.Dict):
        return {key: _cast_obs_array(obs[key], subspace) for key, subspace in space.spaces.items()}  # type: ignore[index]
    return _cast_obs_array(obs, space)  # type: ignore[arg-type]


def _cast_obs_array(array: np.ndarray, space: gym.Space) -> np.ndarray:
    if isinstance(space, spaces.Discrete):
        array = array.reshape(array.shape[0])
    dtype = _space_dtype(space)
    if np.issubdtype(dtype, np.integer) and np.issubdtype(array.dtype, np.inexact):
        array = np.round(array)
    return array.astype(dtype, copy=False)


def _cast_acts(acts: np.ndarray, space: gym.Space) -> np.ndarray:
    n_acts = acts.shape[0]
    if isinstance(space, spaces.Discrete):
        shape: Tuple[int, ...] = (n_acts,)
    else:
        shape = (n_acts, *(space.shape or ()))
    acts = acts.reshape(shape)
    dtype = _space_dtype(space)
    if np.issubdtype(dtype, np.integer) and np.issubdtype(acts.dtype, np.inexact):
        acts = np.round(acts)
    return acts.astype(dtype, copy=False)


def validate_demonstrations(
    episodes: Sequence[Episode],
    observation_space: gym.Space,
    action_space: gym.Space,
    cast: bool = True,
    name: str = "demonstrations",
) -> None:
    """
    Check demonstrations against the environment's spaces, before any training.

    Raises a ``ValueError`` naming the offending field (e.g. ``demonstrations[3].obs``) and the fix for:

    - an empty dataset, or one whose episodes all have zero length;
    - misalignment: ``obs`` not exactly one entry longer than ``acts``, ``rews`` not as long as ``acts``,
      ``infos`` (when present) not as long as ``acts``;
    - NaN or inf in observations, rewards or actions;
    - observations whose shape (or, for ``Dict`` spaces, keys and per-key shapes) differs from the observation
      space, or whose values do not fit its dtype (non-integral or out-of-range values for an integer space such
      as a ``uint8`` image, values outside ``[0, n)`` for a ``Discrete`` observation space);
    - continuous (non-integral) actions for a ``Discrete`` agent, discrete actions outside ``[0, n)``;
    - action shapes that differ from ``Box`` / ``MultiDiscrete`` / ``MultiBinary`` action spaces, and
      out-of-range ``MultiDiscrete`` / non-binary ``MultiBinary`` actions.

    ``Box`` actions outside the space's bounds only give a warning. The checks are vectorised per episode.

    When every check passes and ``cast`` is true, each episode is converted **in place** to the spaces' dtypes:
    observations to the observation space's dtype (imitation datasets come back as float64), actions to int64 of
    shape ``(T,)`` for ``Discrete``, int64 for ``MultiDiscrete`` and the space's dtype otherwise, rewards to float32.
    If any check fails, no episode is modified.

    :param episodes: The demonstrations (from :func:`load_demonstrations`).
    :param observation_space: The agent's observation space.
    :param action_space: The agent's action space.
    :param cast: Whether to convert the arrays to the spaces' dtypes once validated.
    :param name: What the errors call the dataset (e.g. the argument it was given as).
    """
    episodes = list(episodes)
    out_of_bounds_fields: List[str] = []
    if not episodes:
        raise ValueError(f"{name} is empty: give at least one episode with at least one transition")
    for i, episode in enumerate(episodes):
        if not isinstance(episode, Episode):
            raise ValueError(
                f"{name}[{i}] is a {type(episode).__name__}, not an Episode: convert the dataset with "
                "load_demonstrations() first"
            )
        field = f"{name}[{i}]"
        _check_alignment(episode, i, name)
        _check_numeric(episode.rews, f"{field}.rews")
        _check_finite(episode.rews, f"{field}.rews")
        _check_obs(episode.obs, observation_space, f"{field}.obs", len(episode) + 1)
        out_of_bounds = _check_acts(episode.acts, action_space, f"{field}.acts")
        if out_of_bounds is not None:
            out_of_bounds_fields.append(out_of_bounds)
    if sum(len(episode) for episode in episodes) == 0:
        raise ValueError(
            f"{name}: all {len(episodes)} episodes have zero length (no actions): there are no transitions to learn from"
        )
    if out_of_bounds_fields:
        shown = ", ".join(out_of_bounds_fields[:3]) + (", ..." if len(out_of_bounds_fields) > 3 else "")
        warnings.warn(
            f"{len(out_of_bounds_fields)} demonstration episode(s) have actions outside the bounds of {action_space}: "
            f"{shown}; they are kept as they are",
            stacklevel=2,
        )
    if cast:
        for episode in episodes:
            episode.obs = _cast_obs(episode.obs, observation_space)
            episode.acts = _cast_acts(episode.acts, action_space)
            episode.rews = episode.rews.astype(np.float32, copy=False)


# ----------------------------------------------------------------------------------------------------------------
# Summary and collection
# ----------------------------------------------------------------------------------------------------------------


def _channel_first_like(array: np.ndarray, space: gym.Space) -> np.ndarray:
    if not (isinstance(space, spaces.Box) and len(space.shape) == 3 and array.ndim == 4):
        return array
    channels, height, width = space.shape
    if array.shape[1:] == (height, width, channels) and array.shape[1:] != space.shape:
        return np.transpose(array, (0, 3, 1, 2))
    return array


def match_image_layout(episodes: Sequence[Episode], observation_space: gym.Space) -> List[Episode]:
    """
    Transpose channel-last image observations ``(T+1, H, W, C)`` to the channel-first layout of
    ``observation_space`` ``(C, H, W)``.

    Stable-Baselines3 wraps image environments in ``VecTransposeImage``, so a model's observation space is
    channel-first while demonstrations recorded from the raw environment are channel-last. Arrays that
    already match, and non-image observations, are returned as they are.

    :param episodes: Episodes (see :class:`Episode`).
    :param observation_space: The model's observation space.
    :return: Episodes whose image observations follow the space's layout.
    """
    matched = []
    for episode in episodes:
        if isinstance(episode.obs, dict) and isinstance(observation_space, spaces.Dict):
            obs: ObsType = {
                key: _channel_first_like(value, observation_space.spaces[key]) if key in observation_space.spaces else value
                for key, value in episode.obs.items()
            }
        elif isinstance(episode.obs, np.ndarray):
            obs = _channel_first_like(episode.obs, observation_space)
        else:
            obs = episode.obs
        matched.append(episode if obs is episode.obs else dataclasses.replace(episode, obs=obs))
    return matched


def demonstrations_summary(episodes: Sequence[Any]) -> Dict[str, float]:
    """
    Summary statistics of a demonstration dataset.

    :param episodes: Episodes or trajectory-like objects (see :func:`load_demonstrations`).
    :return: ``n_episodes``, ``n_transitions``, ``n_terminated`` (episodes that ended in a true termination),
        ``length_mean`` and ``return_mean`` / ``return_std`` / ``return_min`` / ``return_max`` over episodes
        (undiscounted; NaN for an empty dataset).
    """
    converted = [_as_episode(episode, i) for i, episode in enumerate(episodes)]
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


def _stack_obs(obs_list: List[Any]) -> ObsType:
    if isinstance(obs_list[0], Mapping):
        return {str(key): np.stack([np.asarray(obs[key]) for obs in obs_list]) for key in obs_list[0]}
    return np.stack([np.asarray(obs) for obs in obs_list])


def _is_vectorised(env: Any) -> bool:
    """Whether ``env`` is a gymnasium VectorEnv or a Stable-Baselines3 VecEnv (checked without touching wrappers)."""
    if isinstance(env, gym.vector.VectorEnv):
        return True
    # An SB3 VecEnv can only exist once its module is imported: no need to import (torch-heavy) SB3 here.
    vec_env_module = sys.modules.get("stable_baselines3.common.vec_env.base_vec_env")
    vec_env_class = getattr(vec_env_module, "VecEnv", None)
    return vec_env_class is not None and isinstance(env, vec_env_class)


def collect_episodes(
    env: gym.Env,
    policy: Callable[[Any], Any],
    n_episodes: int,
    seed: Optional[int] = None,
    progress_bar: bool = False,
) -> List[Episode]:
    """
    Record episodes of a policy in a single (non-vectorised) gymnasium environment.

    An episode ends when the environment reports ``terminated`` or ``truncated``. :attr:`Episode.terminated` is
    ``True`` only for a true termination. Each step's info dict is kept (a shallow copy), and the last one gets
    ``"TimeLimit.truncated"`` (``truncated and not terminated``, as in Stable-Baselines3's VecEnvs), so the
    distinction also survives conversion to imitation trajectories. ``Dict`` observations are stored as dicts of
    arrays.

    :param env: A gymnasium environment (not a VecEnv); it must end its episodes (e.g. with a ``TimeLimit``).
    :param policy: Function from one observation to one action, e.g. :class:`sb3_forger.experts.LunarLanderExpert`
        or ``lambda obs: model.predict(obs, deterministic=True)[0]``.
    :param n_episodes: Number of episodes to record.
    :param seed: Seed of the first ``reset`` (later resets continue the environment's random stream) and of the
        action space's sampler.
    :param progress_bar: Whether to show a tqdm progress bar over episodes.
    :return: The recorded episodes.
    """
    if _is_vectorised(env):
        raise TypeError(
            "collect_episodes records from a single gymnasium environment; got a vectorised environment "
            f"({type(env).__name__}): pass one of its sub-environments, or gym.make(env_id)"
        )
    if n_episodes < 0:
        raise ValueError(f"n_episodes must be non-negative, got {n_episodes}")
    if seed is not None:
        env.action_space.seed(seed)
    iterator: Any = range(n_episodes)
    if progress_bar:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="collecting demonstrations", unit="episode")
    episodes: List[Episode] = []
    for episode_index in iterator:
        obs, _ = env.reset(seed=seed if episode_index == 0 else None)
        obs_list, acts_list, rews_list, infos = [obs], [], [], []
        while True:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            obs_list.append(obs)
            acts_list.append(np.asarray(action))
            rews_list.append(float(reward))
            info = dict(info)
            done = bool(terminated) or bool(truncated)
            if done:
                info[TRUNCATION_KEY] = bool(truncated) and not bool(terminated)
            infos.append(info)
            if done:
                break
        episodes.append(
            Episode(
                obs=_stack_obs(obs_list),
                acts=np.stack(acts_list),
                rews=np.asarray(rews_list, dtype=np.float32),
                terminated=bool(terminated),
                infos=infos,
            )
        )
    return episodes
