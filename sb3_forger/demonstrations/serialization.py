"""
Reading and writing demonstration datasets: ``.npz`` files, folders written by ``imitation.data.serialize.save``,
and in-memory sequences of trajectories. Files are read without unpickling anything unless
``load_demonstrations(..., trust_pickle=True)`` (see ``docs/security.md``).
"""

import base64
import dataclasses
import importlib.util
import json
import math
import os
import re
import zipfile
import zlib
from collections.abc import Mapping
from typing import Any, Callable, Dict, List, Optional, Sequence, Set, Union

import numpy as np

from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import to_jsonable
from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations.episode import Episode, ObsType, as_episode, check_alignment
from sb3_forger.demonstrations.errors import DemonstrationFileError, PickleRequiredError
from sb3_forger.demonstrations.minari import is_minari_source, load_minari_demonstrations

# ----------------------------------------------------------------------------------------------------------------
# Loading and saving
# ----------------------------------------------------------------------------------------------------------------


NPZ_FORMAT = "sb3_forger.demonstrations.npz/1"
"""Value of the ``format`` entry of the files written by :func:`save_demonstrations_npz`."""


def _pickle_refusal(path: str, what: str, danger: str = "", advice: str = "") -> PickleRequiredError:
    """
    The refusal of a file that needs unpickling.

    :param what: What in the file needs it.
    :param danger: Why that is refused (default: unpickling runs code).
    :param advice: How to write such files without pickle, if anything is to be said.
    """
    danger = danger or "reading it means unpickling, which can run any code the file holds"
    return PickleRequiredError(
        path,
        f"{what}; {danger}, so it was not read.{' ' + advice if advice else ''} If the file comes from a source you "
        "trust, load it with load_demonstrations(path, trust_pickle=True) and re-save it with save_demonstrations_npz, "
        "which stores no pickle (see docs/security.md)",
    )


@dataclasses.dataclass
class _StoredTrajectory:
    """A trajectory as read from a file, before :func:`as_episode` (imitation's field names)."""

    obs: Any
    acts: Any
    rews: Any
    infos: Optional[List[Any]]
    terminal: bool


def _import_datasets() -> Any:
    try:
        import datasets
    except ImportError as err:
        if importlib.util.find_spec("datasets") is None:
            raise ImportError(
                "Reading an imitation dataset folder needs the datasets package: pip install datasets "
                "(or pip install sb3-forger[demos], which brings imitation and datasets)"
            ) from err
        raise ImportError(
            f"datasets is installed but failed to import ({err}); with numpy<2, pyarrow>=23 is a known cause: "
            "pip install 'pyarrow<23'"
        ) from err
    return datasets


def _import_jsonpickle_decode() -> Callable[[str], Any]:
    try:
        import jsonpickle
    except ImportError as err:
        raise ImportError("trust_pickle=True on an imitation dataset folder needs jsonpickle: pip install jsonpickle") from err
    return jsonpickle.decode


def _split_points(lengths: np.ndarray) -> np.ndarray:
    return np.cumsum(lengths)[:-1]


_DAMAGED = (zipfile.BadZipFile, EOFError, zlib.error, OSError)
"""What reading a truncated or corrupt ``.npz`` raises (besides ``ValueError`` for a damaged array header)."""


def _describe(err: BaseException) -> str:
    """``Type: message`` of an error, with zlib's (whose class is plainly ``error``) named as such."""
    kind = "zlib.error" if isinstance(err, zlib.error) else type(err).__name__
    return f"{kind}: {err}"


def _read_entry(data: Any, key: str, path: str, why_object: str = "") -> np.ndarray:
    """
    One array of an open ``.npz``, with errors that name the file and the entry.

    :param why_object: Appended to the refusal of an object array (what kind of file stores one there).
    """
    if key not in data.files:
        raise DemonstrationFileError(path, f"missing entry {key!r}")
    try:
        return data[key]
    except ValueError as err:
        # numpy says "Object arrays cannot be loaded when allow_pickle=False": the entry is a pickle
        if "allow_pickle" in str(err):
            raise _pickle_refusal(
                path, f"entry {key!r} is an object array (stored as a pickle, not as numbers){why_object}"
            ) from err
        raise DemonstrationFileError(path, f"entry {key!r} cannot be read, the file is corrupt ({err})") from err
    except _DAMAGED as err:
        raise DemonstrationFileError(
            path, f"entry {key!r} cannot be read, the file is truncated or corrupt ({_describe(err)})"
        ) from err


def _check_rows(array: np.ndarray, key: str, rows: int, path: str, expected: str) -> None:
    """Raise unless ``array`` has ``rows`` rows; ``expected`` says where that number comes from."""
    if array.ndim == 0 or array.shape[0] != rows:
        found = "a scalar" if array.ndim == 0 else f"{array.shape[0]} rows"
        raise DemonstrationFileError(path, f"{key} has {found} but {expected} {rows}")


def _read_lengths(data: Any, key: str, path: str) -> np.ndarray:
    """Episode lengths (``lengths``) or split points (``indices``): a 1-d array of non-negative whole numbers."""
    array = _read_entry(data, key, path)
    numeric = np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    if array.ndim != 1 or not numeric or not np.all(np.isfinite(array)) or np.any(array != np.round(array)):
        raise DemonstrationFileError(
            path, f"{key} must be a 1-d array of whole numbers, got dtype {array.dtype} and shape {array.shape}"
        )
    if np.any(array < 0):
        raise DemonstrationFileError(path, f"{key} holds negative values")
    return array.astype(np.int64)


def _decode_json_infos(encoded: np.ndarray, lengths: np.ndarray, path: str) -> List[List[Any]]:
    """The per-step JSON infos of a :func:`save_demonstrations_npz` file, split per episode."""
    if encoded.dtype.kind not in "US":
        raise DemonstrationFileError(path, f"infos has dtype {encoded.dtype}, expected one JSON string per step")
    parts: List[List[Any]] = []
    for episode, part in enumerate(np.split(encoded, _split_points(lengths))):
        decoded = []
        for step, text in enumerate(part):
            try:
                decoded.append(json.loads(str(text)))
            except (ValueError, RecursionError) as err:
                raise DemonstrationFileError(
                    path, f"infos of episode {episode}, step {step} are not valid JSON ({err})"
                ) from err
        parts.append(decoded)
    return parts


def _load_file(path: str, name: str, trust_pickle: bool) -> List[Episode]:
    """A file: sb3_forger's ``.npz``, imitation's legacy ``.npz`` or (trusted only) a pickle of trajectories."""
    with open(path, "rb") as file:
        head = file.read(6)
    if not head:
        raise DemonstrationFileError(path, "the file is empty (0 bytes): it was not written completely")
    if head.startswith(b"PK"):  # a zip archive, which is what .npz is
        return _load_npz(path, name, trust_pickle)
    if head.startswith(b"\x93NUMPY"):
        raise DemonstrationFileError(
            path, "is a single .npy array, not a demonstrations file: save episodes with save_demonstrations_npz"
        )
    if trust_pickle:
        return _load_pickle(path, name)
    if head.startswith(b"\x80"):  # the opcode every pickle of protocol 2 or later starts with
        raise _pickle_refusal(path, "the file is a pickle (such as imitation's old .pkl trajectories), not a .npz")
    raise DemonstrationFileError(
        path,
        "is not a .npz file (no zip header): expected a file written by save_demonstrations_npz, or an imitation "
        "dataset folder",
    )


def _load_pickle(path: str, name: str) -> List[Episode]:
    """A pickled sequence of trajectories (imitation's oldest format): only ever called with ``trust_pickle=True``."""
    try:
        data = np.load(path, allow_pickle=True)
    except Exception as err:  # unpickling can raise anything; say which file it was
        raise DemonstrationFileError(path, f"cannot be read as a pickle of trajectories ({_describe(err)})") from err
    if not isinstance(data, Sequence):
        raise DemonstrationFileError(path, f"holds a pickled {type(data).__name__}, expected a sequence of trajectories")
    return [as_episode(data[i], i, name) for i in range(len(data))]


def _load_npz(path: str, name: str, trust_pickle: bool) -> List[Episode]:
    try:
        data = np.load(path, allow_pickle=trust_pickle)
    except (ValueError, *_DAMAGED) as err:
        raise DemonstrationFileError(
            path, f"is not a readable .npz file, it is truncated or corrupt ({_describe(err)})"
        ) from err
    with data:
        keys = set(data.files)
        if "format" not in keys:
            if "indices" in keys:  # imitation's legacy .npz format
                return _load_legacy_npz(data, path, name)
            if "lengths" in keys:
                raise DemonstrationFileError(path, f"missing entry 'format' (entries: {sorted(keys)})")
            raise DemonstrationFileError(
                path,
                f"is not a demonstrations file written by save_demonstrations_npz (entries: {sorted(keys)}); "
                "expected entries format, obs (or obs/<key>), acts, rews, lengths, terminated",
            )
        file_format = str(_read_entry(data, "format", path))
        if file_format != NPZ_FORMAT:
            raise DemonstrationFileError(
                path, f"unsupported demonstrations format {file_format!r} (this version reads {NPZ_FORMAT!r})"
            )
        obs_keys = sorted(key[len("obs/") :] for key in keys if key.startswith("obs/"))
        missing = [key for key in ("acts", "rews", "lengths", "terminated") if key not in keys]
        if not obs_keys and "obs" not in keys:
            missing.insert(0, "obs")
        if missing:
            raise DemonstrationFileError(
                path,
                f"missing entr{'y' if len(missing) == 1 else 'ies'} {', '.join(repr(key) for key in missing)} (a file "
                "written by save_demonstrations_npz has format, obs (or obs/<key>), acts, rews, lengths, terminated)",
            )
        lengths = _read_lengths(data, "lengths", path)
        terminated = _read_entry(data, "terminated", path)
        acts = _read_entry(data, "acts", path)
        rews = _read_entry(data, "rews", path)
        obs: ObsType = (
            {key: _read_entry(data, f"obs/{key}", path) for key in obs_keys} if obs_keys else _read_entry(data, "obs", path)
        )
        infos_json = _read_entry(data, "infos", path) if "infos" in keys else None

    n_episodes, n_steps = len(lengths), int(lengths.sum())
    if terminated.shape != (n_episodes,):
        raise DemonstrationFileError(
            path, f"terminated has shape {terminated.shape}, expected ({n_episodes},) (one flag per episode)"
        )
    terminated = terminated.astype(bool)
    for key, array in (("acts", acts), ("rews", rews)):
        _check_rows(array, key, n_steps, path, "lengths sum to")
    for suffix, array in (obs.items() if isinstance(obs, dict) else [("", obs)]):
        field = f"obs/{suffix}" if suffix else "obs"
        if array.ndim == 0 or array.shape[0] != n_steps + n_episodes:
            rows = "a scalar" if array.ndim == 0 else f"{array.shape[0]} rows"
            raise DemonstrationFileError(
                path,
                f"{field} has {rows}, expected sum(lengths) + n_episodes = {n_steps + n_episodes} "
                "(each episode stores T+1 observations)",
            )
    if infos_json is not None:
        if infos_json.ndim != 1 or len(infos_json) != n_steps:
            raise DemonstrationFileError(path, f"infos has shape {infos_json.shape} but lengths sum to {n_steps}")
        infos_parts: List[Optional[List[Any]]] = list(_decode_json_infos(infos_json, lengths, path))
    else:
        infos_parts = [None] * n_episodes

    step_splits = _split_points(lengths)
    obs_splits = _split_points(lengths + 1)
    acts_parts = np.split(acts, step_splits)
    rews_parts = np.split(rews, step_splits)
    if isinstance(obs, dict):
        per_key = {key: np.split(value, obs_splits) for key, value in obs.items()}
        obs_parts: List[ObsType] = [{key: parts[i] for key, parts in per_key.items()} for i in range(n_episodes)]
    else:
        obs_parts = list(np.split(obs, obs_splits))
    return [
        Episode(obs=obs_parts[i], acts=acts_parts[i], rews=rews_parts[i], terminated=bool(terminated[i]), infos=infos_parts[i])
        for i in range(n_episodes)
    ]


def _load_legacy_npz(data: Any, path: str, name: str) -> List[Episode]:
    """
    imitation's legacy ``.npz``: ``obs``, ``acts``, ``infos``, ``terminal``, ``rews`` and ``indices`` (the step at
    which each episode after the first starts), read as imitation's ``serialize.load`` did but without pickle
    unless ``data`` was opened with ``allow_pickle=True``. Its ``infos`` are an object array, hence a pickle.
    """
    keys = set(data.files)
    missing = [key for key in ("obs", "acts", "terminal") if key not in keys]
    if missing:
        raise DemonstrationFileError(
            path,
            f"has 'indices' (imitation's legacy .npz format) but no {', '.join(repr(key) for key in missing)}: "
            "expected entries obs, acts, infos, terminal, rews, indices",
        )
    indices = _read_lengths(data, "indices", path)
    obs = _read_entry(data, "obs", path)
    acts = _read_entry(data, "acts", path)
    terminal = _read_entry(data, "terminal", path)
    rews = _read_entry(data, "rews", path) if "rews" in keys else None
    why = ": imitation's legacy .npz format stores its per-step info dicts that way"
    infos = _read_entry(data, "infos", path, why) if "infos" in keys else None

    if acts.ndim == 0:
        raise DemonstrationFileError(path, "acts is a scalar, expected one action per step")
    n_steps, n_episodes = acts.shape[0], len(indices) + 1
    if np.any(np.diff(indices) < 0) or (len(indices) and indices[-1] > n_steps):
        raise DemonstrationFileError(path, f"indices must be non-decreasing step numbers in [0, {n_steps}]")
    if terminal.shape != (n_episodes,):
        raise DemonstrationFileError(path, f"terminal has shape {terminal.shape}, expected ({n_episodes},) (one per episode)")
    if obs.ndim == 0 or obs.shape[0] != n_steps + n_episodes:
        raise DemonstrationFileError(
            path, f"obs has shape {obs.shape}, expected {n_steps + n_episodes} rows (each episode stores T+1 observations)"
        )
    for key, array in (("rews", rews), ("infos", infos)):
        if array is not None:
            _check_rows(array, key, n_steps, path, "the number of actions is")
    if rews is None:
        raise ValueError(
            f"{name}[0].rews is missing: {path} has no rews entry (saved from imitation's plain Trajectory); ForgER "
            "needs environment rewards, record demonstrations as TrajectoryWithRew"
        )
    if infos is not None and infos.dtype != object:
        raise DemonstrationFileError(path, f"infos has dtype {infos.dtype}, expected one info dict per step")

    obs_parts = np.split(obs, indices + np.arange(len(indices)) + 1)  # each episode has one more observation
    acts_parts, rews_parts = np.split(acts, indices), np.split(rews, indices)
    infos_parts: List[Optional[List[Any]]] = (
        [list(part) for part in np.split(infos, indices)] if infos is not None else [None] * n_episodes
    )
    return [
        as_episode(
            _StoredTrajectory(
                obs=obs_parts[i],
                acts=acts_parts[i],
                rews=rews_parts[i],
                infos=infos_parts[i],
                terminal=bool(terminal[i]),
            ),
            i,
            name,
        )
        for i in range(n_episodes)
    ]


class _UnsupportedTag(Exception):
    """A jsonpickle tag the plain-JSON reader of infos does not decode (see :class:`_NumpyInfoDecoder`)."""

    def __init__(self, where: str, tag: str) -> None:
        super().__init__(where, tag)
        self.where = where
        self.tag = tag


@dataclasses.dataclass(frozen=True)
class _Name:
    """A ``py/function`` or ``py/type`` name, kept as text: nothing is ever imported by name."""

    kind: str
    name: str


_NUMPY_NAMES = {
    ("py/function", "numpy.core.multiarray._reconstruct"),
    ("py/function", "numpy._core.multiarray._reconstruct"),
    ("py/function", "numpy.core.multiarray.scalar"),
    ("py/function", "numpy._core.multiarray.scalar"),
    ("py/type", "numpy.ndarray"),
    ("py/type", "numpy.dtype"),
}
_DTYPE_NAME = re.compile(r"[biufcUS][0-9]{1,4}")  # bool, integers, floats, complex, fixed-size strings: no objects


class _NumpyInfoDecoder:
    """
    Reads one info, already parsed by ``json.loads``, as jsonpickle would, but only for values that are plain JSON,
    tuples (``py/tuple``) and numpy arrays, scalars and dtypes of numbers, booleans or strings: the encodings that
    ``imitation.data.serialize.save`` gives the ``terminal_observation`` arrays and numpy counts that SB3's VecEnvs
    put in infos. Those are rebuilt with ``np.frombuffer``, never by calling or importing what the file names. Any
    other tag raises :class:`_UnsupportedTag`.

    Objects get the numbers jsonpickle's ``Unpickler`` gives them (dicts, lists and ``py/reduce`` values, in the
    order they are met, from 0), so that ``py/id`` references resolve to the same objects as with jsonpickle.
    """

    def __init__(self) -> None:
        self.objects: List[Any] = []
        self.open: Set[int] = set()  # numbers of the objects being decoded: a py/id to one of them is a cycle, refused
        self.reduce_depth = 0  # names are parts of a py/reduce, never values of their own

    def decode(self, value: Any, where: str = "") -> Any:
        if isinstance(value, list):
            items: List[Any] = []
            index = self._number(items)
            items.extend(self.decode(item, f"{where}[{i}]") for i, item in enumerate(value))
            self.open.discard(index)
            return items
        if not isinstance(value, dict):
            return value
        tags = [key for key in value if key.startswith("py/")]
        if not tags:
            mapping: Dict[str, Any] = {}
            index = self._number(mapping)
            for key, item in value.items():
                mapping[key] = self.decode(item, f"{where}[{key!r}]")
            self.open.discard(index)
            return mapping
        if len(value) != 1:
            raise _UnsupportedTag(where, tags[0])
        ((tag, body),) = value.items()
        if tag == "py/tuple" and isinstance(body, list):
            return tuple(self.decode(item, f"{where}[{i}]") for i, item in enumerate(body))
        if tag == "py/b64" and isinstance(body, str):
            try:
                return base64.b64decode(body, validate=True)
            except ValueError as err:  # binascii.Error
                raise _UnsupportedTag(where, tag) from err
        if tag == "py/id" and type(body) is int and 0 <= body < len(self.objects) and body not in self.open:
            return self.objects[body]
        if tag in ("py/function", "py/type") and (tag, body) in _NUMPY_NAMES and self.reduce_depth:
            return _Name(tag, body)
        if tag == "py/reduce" and isinstance(body, list) and 2 <= len(body) <= 5:
            index = self._number(None)
            self.reduce_depth += 1
            parts = [self.decode(item, where) for item in body] + [None] * (5 - len(body))
            self.reduce_depth -= 1
            try:
                self.objects[index] = self._build(parts, where)
            except (TypeError, ValueError) as err:  # e.g. a dtype name numpy does not know ("i3")
                raise _UnsupportedTag(where, tag) from err
            self.open.discard(index)
            return self.objects[index]
        raise _UnsupportedTag(where, tag)

    def _number(self, value: Any) -> int:
        """Give ``value`` the next object number, open until its parts are decoded."""
        self.objects.append(value)
        self.open.add(len(self.objects) - 1)
        return len(self.objects) - 1

    def _build(self, parts: List[Any], where: str) -> Any:
        """The value of a ``py/reduce`` (callable, args, state, listitems, dictitems) if it is a numpy one."""
        function, args, state, list_items, dict_items = parts
        if not isinstance(function, _Name) or not isinstance(args, tuple) or list_items or dict_items:
            raise _UnsupportedTag(where, "py/reduce")
        if function.name == "numpy.dtype":
            if (
                len(args) != 3
                or not isinstance(args[0], str)
                or not _DTYPE_NAME.fullmatch(args[0])
                or args[1:] != (False, True)
            ):
                raise _UnsupportedTag(where, "py/reduce")
            # state: (3, byte order, subarray, names, fields, itemsize, alignment, flags); no subarrays, no fields
            if not (isinstance(state, tuple) and len(state) == 8 and state[0] == 3 and state[2:5] == (None, None, None)):
                raise _UnsupportedTag(where, "py/reduce")
            dtype = np.dtype(args[0])
            return dtype.newbyteorder(state[1]) if state[1] in ("<", ">") else dtype
        if function.name.endswith(".scalar"):
            if len(args) != 2 or not isinstance(args[0], np.dtype) or not isinstance(args[1], bytes) or state is not None:
                raise _UnsupportedTag(where, "py/reduce")
            if len(args[1]) != args[0].itemsize:
                raise _UnsupportedTag(where, "py/reduce")
            return np.frombuffer(args[1], dtype=args[0])[0]
        if function.name.endswith("._reconstruct"):
            if args != (_Name("py/type", "numpy.ndarray"), (0,), b"b") or not isinstance(state, tuple) or len(state) != 5:
                raise _UnsupportedTag(where, "py/reduce")
            version, shape, dtype, fortran, data = state
            valid_shape = isinstance(shape, tuple) and all(type(n) is int and n >= 0 for n in shape)  # math.prod: no overflow
            if version != 1 or not valid_shape or not isinstance(dtype, np.dtype) or not isinstance(data, bytes):
                raise _UnsupportedTag(where, "py/reduce")
            if type(fortran) is not bool or len(data) != math.prod(shape) * dtype.itemsize:
                raise _UnsupportedTag(where, "py/reduce")
            # a writable copy, as unpickling gives
            return np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C").copy(order="K")
        raise _UnsupportedTag(where, "py/reduce")


def _decode_folder_info(text: Any, path: str, episode: int, step: int) -> Any:
    """One info of an imitation folder: plain JSON and numpy values; other jsonpickle objects are refused, never built."""
    if not isinstance(text, str):
        raise DemonstrationFileError(
            path, f"infos of episode {episode}, step {step} is a {type(text).__name__}, expected a JSON string"
        )
    try:
        info = json.loads(text)
    except (ValueError, RecursionError) as err:
        raise DemonstrationFileError(path, f"infos of episode {episode}, step {step} are not valid JSON ({err})") from err
    try:
        return _NumpyInfoDecoder().decode(info)
    except RecursionError as err:
        raise DemonstrationFileError(path, f"infos of episode {episode}, step {step} are nested too deeply") from err
    except _UnsupportedTag as err:
        raise _pickle_refusal(
            path,
            f"infos of episode {episode}, step {step} hold a jsonpickle-encoded object (key {err.tag!r}"
            f"{' at info' + err.where if err.where else ''}) other than a numpy array or number, such as a class "
            "instance",
            danger="decoding it with jsonpickle can build any object and run any code the file holds",
            advice="Infos of plain numbers, strings, lists, dicts and numpy arrays load without it: convert other "
            "values (e.g. with sb3_forger.common.json_utils.to_jsonable) before saving.",
        ) from None


def _load_folder(path: str, name: str, trust_pickle: bool) -> List[Episode]:
    """
    A folder written by ``imitation.data.serialize.save`` (a HuggingFace ``datasets`` folder), read with
    ``datasets.load_from_disk``, as imitation's ``serialize.load`` reads it except for the infos: imitation stores
    them as jsonpickle strings, which are parsed here as JSON, with numpy arrays and numbers rebuilt from their bytes
    and any other object refused (:class:`_NumpyInfoDecoder`); jsonpickle decodes them only with ``trust_pickle=True``.
    """
    datasets = _import_datasets()
    try:
        dataset = datasets.load_from_disk(path)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DemonstrationFileError(
            path,
            f"is a folder but not a readable dataset written by imitation.data.serialize.save ({_describe(err)})",
        ) from err
    if not isinstance(dataset, datasets.Dataset):
        raise DemonstrationFileError(
            path, f"holds a {type(dataset).__name__}, expected the single Dataset that imitation.data.serialize.save writes"
        )
    columns = set(dataset.column_names)
    missing = [column for column in ("obs", "acts", "infos", "terminal") if column not in columns]
    if missing:
        raise DemonstrationFileError(
            path,
            f"has no column{'s' if len(missing) > 1 else ''} {', '.join(missing)} (columns: {sorted(columns)}); a "
            "folder written by imitation.data.serialize.save has obs, acts, infos, terminal and rews",
        )
    if "rews" not in columns and len(dataset):
        raise ValueError(
            f"{name}[0].rews is missing: {path} has no rews column (saved from imitation's plain Trajectory); ForgER "
            "needs environment rewards, record demonstrations as TrajectoryWithRew (e.g. with "
            "imitation.data.rollout.rollout) or build Episode objects with rews"
        )
    jsonpickle_decode = _import_jsonpickle_decode() if trust_pickle else None
    # plain Python rows whatever format the folder's state.json asks for, then arrays as imitation's transform builds them
    dataset = dataset.with_format(None)
    episodes = []
    for i in range(len(dataset)):
        try:
            row = dataset[i]
            arrays = {column: np.asarray(row[column]) for column in ("obs", "acts", "rews", "terminal")}
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise DemonstrationFileError(path, f"episode {i} cannot be read ({_describe(err)})") from err
        if jsonpickle_decode is not None:
            infos = [jsonpickle_decode(text) for text in row["infos"]]
        else:
            infos = [_decode_folder_info(text, path, i, step) for step, text in enumerate(row["infos"])]
        trajectory = _StoredTrajectory(
            obs=arrays["obs"], acts=arrays["acts"], rews=arrays["rews"], infos=infos, terminal=bool(arrays["terminal"])
        )
        episodes.append(as_episode(trajectory, i, name))
    return episodes


def load_demonstrations(
    source: Union[PathType, Sequence[Any]], name: str = "demonstrations", *, trust_pickle: bool = False
) -> List[Episode]:
    """
    Load demonstrations as a list of aligned :class:`Episode`.

    ``source`` may be:

    - a sequence of :class:`Episode`, of imitation ``TrajectoryWithRew`` or of look-alike objects with ``obs``
      (T+1 entries, an array or a dict / imitation ``DictObs``), ``acts`` (T), ``rews`` (T), ``infos``
      (T or ``None``) and ``terminal``. A trajectory without rewards (imitation's plain ``Trajectory``) is
      rejected with a ``ValueError`` naming ``rews``;
    - a path to a folder written by ``imitation.data.serialize.save`` (needs ``pip install datasets``, which
      imitation brings);
    - a path to a ``.npz`` file written by :func:`save_demonstrations_npz`, or to one in imitation's legacy ``.npz``
      format (with ``indices``);
    - a :class:`minari.MinariDataset`, or ``"minari:<dataset_id>"`` for a dataset of the local Minari root (never
      downloaded; see :func:`sb3_forger.demonstrations.minari.load_minari_demonstrations`, needs ``pip install
      "sb3-forger[minari]"``).

    Files are read without building arbitrary objects: ``.npz`` entries with ``allow_pickle=False``, the infos of
    an imitation folder as JSON (the numpy arrays and numbers jsonpickle stores in them, such as SB3's
    ``terminal_observation``, are rebuilt from their bytes). A file that needs unpickling (a legacy ``.npz``, whose
    infos are an object array; an imitation folder whose infos hold other jsonpickle objects, such as class
    instances; a pickled list of trajectories) raises :class:`PickleRequiredError`, because unpickling runs
    whatever code the file holds. Pass ``trust_pickle=True`` only for a file from a source you trust; re-saving it
    with :func:`save_demonstrations_npz` gives a file that needs no trust. A damaged or incomplete file raises
    :class:`DemonstrationFileError` naming it.

    imitation's ``terminal`` is ``True`` for time-limit truncations too. The last info's ``"TimeLimit.truncated"``
    (recorded by Stable-Baselines3's VecEnvs, hence by ``imitation.data.rollout.rollout`` with
    ``exclude_infos=False``) tells them apart: a truncated episode gets ``terminated=False`` so that its last state
    is bootstrapped. **Without infos, ``terminal=True`` is taken as a true termination.**

    Only the alignment (``len(obs) == len(acts) + 1``, ``len(rews) == len(acts)``) is checked here; call
    :func:`validate_demonstrations` to check the data against the environment's spaces and cast it to their dtypes.

    :param source: The demonstrations, or where to read them.
    :param name: What the errors call the dataset (e.g. the argument it was given as).
    :param trust_pickle: Whether files that can only be read by unpickling may be unpickled (``True`` only for
        files from a trusted source). Has no effect on in-memory sequences.
    :return: The episodes, in order.
    """
    if not isinstance(trust_pickle, bool):
        raise TypeError(f"trust_pickle must be True or False, got {trust_pickle!r}")
    if is_minari_source(source):
        episodes = load_minari_demonstrations(source, name)
    elif isinstance(source, (str, bytes, os.PathLike)):
        path = os.fsdecode(source)
        if os.path.isdir(path):
            episodes = _load_folder(path, name, trust_pickle)
        elif os.path.exists(path):
            episodes = _load_file(path, name, trust_pickle)
        else:
            raise FileNotFoundError(f"No demonstrations at {path!r}: expected an imitation dataset folder or a .npz file")
    elif isinstance(source, Mapping):
        hint = ""
        if "obs" in source and "acts" in source:
            hint = "; this looks like a single episode: pass [Episode(obs=..., acts=..., rews=..., terminated=...)]"
        raise TypeError(
            f"Cannot load demonstrations from a {type(source).__name__} (keys {sorted(map(str, source))}): expected a "
            "list of Episode / TrajectoryWithRew (or look-alikes with obs, acts, rews, terminal), a path to an "
            f"imitation dataset folder or a path to a .npz file{hint}"
        )
    elif isinstance(source, Sequence) or (hasattr(source, "__len__") and hasattr(source, "__getitem__")):
        if isinstance(source, Episode) or hasattr(source, "acts"):
            raise TypeError("load_demonstrations expects a sequence of episodes: wrap a single episode in a list")
        episodes = [as_episode(source[i], i, name) for i in range(len(source))]
    else:
        raise TypeError(
            f"Cannot load demonstrations from {type(source).__name__}: expected a sequence of Episode / TrajectoryWithRew, "
            "an imitation dataset folder or a .npz file"
        )
    for i, episode in enumerate(episodes):
        check_alignment(episode, i, name)
    return episodes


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
    episodes = [as_episode(episode, i) for i, episode in enumerate(episodes)]
    if not episodes:
        raise ValueError("demonstrations is empty: there is nothing to save")
    for i, episode in enumerate(episodes):
        check_alignment(episode, i)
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
