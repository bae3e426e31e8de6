"""
Minari datasets in and out.

`Minari <https://minari.farama.org>`_ is Farama's format for offline RL datasets. This module reads them as
demonstrations and writes the tiered datasets of :mod:`sb3_forger.tiers` as Minari datasets:

- in: :func:`load_minari_demonstrations` turns a :class:`minari.MinariDataset`, or ``"minari:<dataset_id>"`` (a
  dataset of the local Minari root, ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``), into aligned
  :class:`~sb3_forger.demonstrations.Episode`. :func:`~sb3_forger.demonstrations.load_demonstrations` and
  ``ForgERDQN(demonstrations=...)`` accept both forms. Nothing is ever downloaded: fetch a remote dataset first with
  ``minari download <dataset_id>``;
- out: :func:`save_minari_dataset` writes episodes as a Minari dataset, :func:`collect_minari_dataset` records a
  tier (``sb3-forger collect-demos --format minari --dataset-id ns/name-v0``) with the tier's metadata under the
  ``"sb3_forger"`` key of the dataset's metadata and ``ref_min_score`` / ``ref_max_score`` (the mean returns of a
  random policy and of the noise-free expert), so that ``minari.get_normalized_score`` works.

Minari 0.5.4 needs numpy >= 2 and Python >= 3.11: ``pip install "sb3-forger[minari]"`` (``minari[hdf5]``). Minari is
imported only when one of these functions runs; its ``DataCollector`` (which needs jax) is not used.
"""

import contextlib
import os
import re
import shutil
import sys
import tempfile
import uuid
import warnings
from collections.abc import Mapping
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.demonstrations import TRUNCATION_KEY, DemonstrationFileError, Episode, collect_episodes

__all__ = [
    "MINARI_PREFIX",
    "check_dataset_id",
    "check_dataset_spaces",
    "collect_minari_dataset",
    "describe_minari_dataset",
    "is_minari_source",
    "load_minari_demonstrations",
    "minari_dataset_path",
    "minari_root",
    "minari_source_to_store",
    "open_minari_dataset",
    "reference_scores",
    "save_minari_dataset",
]

MINARI_PREFIX = "minari:"
"""Prefix of a demonstrations source that names a dataset of the local Minari root: ``"minari:ns/name-v0"``."""
METADATA_KEY = "sb3_forger"
"""Key of the Minari dataset metadata under which :func:`collect_minari_dataset` stores the tier's metadata."""
INFOS_PER_ACTION = "one per action: infos[t] is the info returned by the step of actions[t] (no reset info)"
"""How :func:`save_minari_dataset` lays out infos (Minari's ``DataCollector`` also stores the reset info first)."""
INSTALL_HINT = (
    'pip install "sb3-forger[minari]" (minari[hdf5] >= 0.5.4; it needs numpy >= 2 and Python >= 3.11, so it installs on '
    "the newest stack only, not on the default stack pinned to numpy < 2)"
)
_DATASET_ID = re.compile(r"^(?:(?P<namespace>[-_\w][-_\w/]*[-_\w]+)/)?(?P<name>[-_\w]+?)-v(?P<version>\d+)$")
"""Minari's dataset id syntax, ``(namespace/)name-v<version>``, with the version required (Minari requires it too)."""

MinariSource = Union[str, Any]


def is_minari_source(source: Any) -> bool:
    """
    Whether ``source`` is a Minari dataset: a ``"minari:<dataset_id>"`` string or a :class:`minari.MinariDataset`.

    Checked without importing Minari (a ``MinariDataset`` can only exist once Minari is imported). A file whose
    name starts with ``minari:`` can still be read as a path: write it ``./minari:...``.

    :param source: A demonstrations source.
    :return: Whether it names or is a Minari dataset.
    """
    if isinstance(source, str):
        return source.startswith(MINARI_PREFIX)
    module = sys.modules.get("minari.dataset.minari_dataset")
    dataset_class = getattr(module, "MinariDataset", None)
    return dataset_class is not None and isinstance(source, dataset_class)


def _import_minari() -> Any:
    try:
        import minari
    except ImportError as err:
        raise ImportError(f"Minari datasets need the minari package ({err}): {INSTALL_HINT}") from err
    return minari


def check_dataset_id(dataset_id: Any, what: str = "dataset_id") -> str:
    """
    Check a Minari dataset id: ``(namespace/)name-v<version>``, e.g. ``"sb3_forger/cartpole-medium-v0"``.

    :param dataset_id: The id.
    :param what: What the error calls it (an option, an argument).
    :return: The id.
    :raises ValueError: If it is not such an id.
    """
    if not isinstance(dataset_id, str) or not _DATASET_ID.match(dataset_id):
        raise ValueError(
            f"{what} {dataset_id!r} is not a Minari dataset id: expected (namespace/)name-v<version> with letters, digits, "
            "'-' and '_' (a namespace of at least 2 characters), e.g. sb3_forger/cartpole-medium-v0"
        )
    return dataset_id


def minari_root() -> str:
    """
    The local Minari root: ``$MINARI_DATASETS_PATH``, or ``~/.minari/datasets`` (created if missing, as Minari does).

    :return: The folder.
    """
    _import_minari()
    from minari.storage.datasets_root_dir import get_dataset_path

    return os.fspath(get_dataset_path())


def minari_dataset_path(dataset_id: str) -> str:
    """
    Where a dataset of the local Minari root lives: ``$MINARI_DATASETS_PATH/<dataset_id>`` (default root
    ``~/.minari/datasets``); its data are in the ``data`` folder inside.

    :param dataset_id: The dataset id.
    :return: The dataset's folder (it may not exist).
    """
    check_dataset_id(dataset_id)
    return os.path.join(minari_root(), dataset_id)


def _local_ids(minari: Any) -> List[str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari warns about each misconfigured local dataset
        return sorted(minari.list_local_datasets())


def open_minari_dataset(source: MinariSource) -> Any:
    """
    The :class:`minari.MinariDataset` of a source: the dataset itself, or ``"minari:<dataset_id>"`` opened from the
    local Minari root (never downloaded).

    :param source: A ``MinariDataset`` or ``"minari:<dataset_id>"``.
    :return: The dataset.
    :raises FileNotFoundError: If the id is not in the local root (the message lists the local ids and says how to
        download it).
    :raises DemonstrationFileError: If the local dataset cannot be read.
    """
    minari = _import_minari()
    if not isinstance(source, str):
        if not is_minari_source(source):
            raise TypeError(f"expected a minari.MinariDataset or 'minari:<dataset_id>', got {type(source).__name__}")
        return source
    if not source.startswith(MINARI_PREFIX):
        raise ValueError(f"{source!r} does not name a Minari dataset: write it 'minari:<dataset_id>'")
    dataset_id = check_dataset_id(source[len(MINARI_PREFIX) :], f"{source!r}: the dataset id")
    folder = minari_dataset_path(dataset_id)
    data_path = os.path.join(folder, "data")
    if not os.path.isdir(data_path):
        local = _local_ids(minari)
        shown = ", ".join(local[:10]) + (f" and {len(local) - 10} more" if len(local) > 10 else "") if local else "none"
        raise FileNotFoundError(
            f"No local Minari dataset {dataset_id!r} (looked in {folder}; the root is $MINARI_DATASETS_PATH or "
            f"~/.minari/datasets). Local datasets (minari.list_local_datasets()): {shown}. Datasets are never "
            f"downloaded here: fetch a remote one first with `minari download {dataset_id}`"
        )
    try:
        return minari.MinariDataset(data_path)
    except (ValueError, KeyError, OSError, AssertionError) as err:
        raise DemonstrationFileError(data_path, f"cannot be read as a Minari dataset ({type(err).__name__}: {err})") from err


# ----------------------------------------------------------------------------------------------------------------
# Minari in
# ----------------------------------------------------------------------------------------------------------------


def _as_obs(value: Any, field: str) -> Union[np.ndarray, Dict[str, np.ndarray]]:
    """Observations as an array, or a dict of arrays; Tuple and nested Dict observations are refused."""
    if isinstance(value, Mapping):
        obs = {}
        for key, item in value.items():
            if isinstance(item, (Mapping, tuple)):
                raise ValueError(
                    f"{field}[{key!r}] is a {'dict' if isinstance(item, Mapping) else 'tuple'}: nested Dict and Tuple "
                    "observation spaces are not supported (flatten them, e.g. with gymnasium's FlattenObservation)"
                )
            obs[str(key)] = np.asarray(item)
        return obs
    if isinstance(value, tuple):
        raise ValueError(
            f"{field} is a tuple (a Tuple observation space): not supported, use Box, Discrete, MultiDiscrete, "
            "MultiBinary or Dict observations (flatten it, e.g. with gymnasium's FlattenObservation)"
        )
    return np.asarray(value)


def _decode_strings(array: np.ndarray) -> np.ndarray:
    """HDF5 gives strings back as bytes: decode them (arrays of anything else are returned as they are)."""
    if array.dtype.kind == "S" or (array.dtype == object and array.size and isinstance(array.flat[0], bytes)):
        return np.array([item.decode("utf-8") if isinstance(item, bytes) else item for item in array.tolist()], dtype=object)
    return array


def _info_rows(infos: Mapping, n_acts: int, per_action: bool, field: str) -> Dict[str, Any]:
    """
    The per-step part of a Minari infos dict: each array trimmed to ``n_acts`` rows aligned with the actions.

    Minari's ``DataCollector`` stores the reset info first (``n_acts + 1`` rows): that row is dropped.
    """
    rows: Dict[str, Any] = {}
    for key, value in infos.items():
        if isinstance(value, Mapping):
            rows[str(key)] = _info_rows(value, n_acts, per_action, f"{field}[{key!r}]")
            continue
        array = _decode_strings(np.asarray(value))
        n_rows = int(array.shape[0]) if array.ndim else 0
        if n_rows == n_acts + 1 and not per_action:
            array = array[1:]
        elif n_rows != n_acts:
            raise ValueError(
                f"{field}[{key!r}] has {n_rows} entries for {n_acts} actions: expected {n_acts} (one per action) or "
                f"{n_acts + 1} (the reset info first, as Minari's DataCollector stores it)"
            )
        rows[str(key)] = array
    return rows


def _row(rows: Mapping, t: int) -> Dict[str, Any]:
    return {key: _row(value, t) if isinstance(value, Mapping) else value[t] for key, value in rows.items()}


def _episode_infos(
    infos: Any, n_acts: int, terminated: bool, truncated: bool, per_action: bool, field: str
) -> Optional[List[Dict[str, Any]]]:
    """One info dict per action, the last one with ``"TimeLimit.truncated"`` as :func:`collect_episodes` records it."""
    if not isinstance(infos, Mapping) or not infos or n_acts == 0:
        return None
    rows = _info_rows(infos, n_acts, per_action, field)
    per_step = [_row(rows, t) for t in range(n_acts)]
    per_step[-1][TRUNCATION_KEY] = bool(truncated and not terminated)
    return per_step


def _episode_from_minari(data: Any, index: int, name: str, per_action: bool) -> Episode:
    """One :class:`minari.EpisodeData` as an :class:`Episode` (only the alignment-free checks here)."""
    field = f"{name}[{index}]"
    actions = data.actions
    if isinstance(actions, (Mapping, tuple)):
        raise ValueError(
            f"{field}.acts is a {'dict' if isinstance(actions, Mapping) else 'tuple'} (a Dict or Tuple action space): "
            "ForgERDQN needs a Discrete action space; map the actions first (e.g. sb3_forger.discretize)"
        )
    acts = np.asarray(actions)
    rews = np.asarray(data.rewards)
    if np.issubdtype(rews.dtype, np.number) or rews.dtype == np.bool_:
        rews = rews.astype(np.float32, copy=False)
    terminations = np.asarray(data.terminations, dtype=bool).reshape(-1)
    truncations = np.asarray(data.truncations, dtype=bool).reshape(-1)
    n_rews = int(rews.shape[0]) if rews.ndim else 0
    for flags, what in ((terminations, "terminations"), (truncations, "truncations")):
        if flags.shape[0] != n_rews:
            raise ValueError(
                f"{field}: {what} has {flags.shape[0]} entries for {n_rews} rewards: Minari stores one flag per step"
            )
        early = np.flatnonzero(flags[:-1])
        if early.size:
            raise ValueError(
                f"{field}: {what}[{early[0]}] is True before the last step ({n_rews - 1}): an episode ends at its first "
                "termination or truncation; the dataset joins several episodes into one, split them"
            )
    terminated = bool(terminations[-1]) if n_rews else False
    truncated = bool(truncations[-1]) if n_rews else False
    infos = _episode_infos(
        data.infos, int(acts.shape[0]) if acts.ndim else 0, terminated, truncated, per_action, f"{field}.infos"
    )
    # a truncated (or cut) episode bootstraps its last state: only a true termination sets terminated
    return Episode(obs=_as_obs(data.observations, f"{field}.obs"), acts=acts, rews=rews, terminated=terminated, infos=infos)


def _sb3_forger_metadata(dataset: Any) -> Optional[Dict[str, Any]]:
    """The tier metadata :func:`collect_minari_dataset` stored in the dataset, if any."""
    block = dataset.storage.metadata.get(METADATA_KEY)
    return block if isinstance(block, dict) else None


def load_minari_demonstrations(source: MinariSource, name: str = "demonstrations") -> List[Episode]:
    """
    The episodes of a Minari dataset as aligned :class:`Episode`.

    Each :class:`minari.EpisodeData` (``observations`` with one entry more than ``actions``, ``rewards``,
    ``terminations``, ``truncations``, ``infos``) becomes an episode with ``terminated`` set by its last termination
    flag: a truncated episode gets ``terminated=False``, so its last state is bootstrapped. ``Dict`` observations stay
    dicts of arrays. Infos become one dict per action (Minari's reset info, when stored first, is dropped) and the
    last one gets ``"TimeLimit.truncated"``. Only the structure is checked here; ``validate_demonstrations`` checks
    the data against an environment's spaces and :func:`check_dataset_spaces` the dataset's recorded spaces.

    :param source: A :class:`minari.MinariDataset` (all its episodes, or those it was filtered to), or
        ``"minari:<dataset_id>"`` for a dataset of the local Minari root.
    :param name: What the errors call the dataset.
    :return: The episodes, in the dataset's order.
    """
    dataset = open_minari_dataset(source)
    block = _sb3_forger_metadata(dataset)
    per_action = block is not None and block.get("infos_rows") == INFOS_PER_ACTION
    return [_episode_from_minari(data, i, name, per_action) for i, data in enumerate(dataset.iterate_episodes())]


def _space_problem(recorded: gym.Space, space: gym.Space) -> Optional[str]:
    """Why data of the ``recorded`` space cannot be data of ``space`` (``None`` if it can; bounds and dtypes aside)."""
    if isinstance(space, spaces.Dict):
        if not isinstance(recorded, spaces.Dict):
            return f"{recorded} is not a Dict space"
        if set(recorded.spaces) != set(space.spaces):
            return f"its keys {sorted(recorded.spaces)} differ from {sorted(space.spaces)}"
        for key, subspace in space.spaces.items():
            problem = _space_problem(recorded.spaces[key], subspace)
            if problem is not None:
                return f"[{key!r}]: {problem}"
        return None
    if not isinstance(recorded, type(space)) and not isinstance(space, type(recorded)):
        return f"{type(recorded).__name__} is not {type(space).__name__}"
    if isinstance(space, spaces.Discrete):
        if (int(recorded.n), int(recorded.start)) != (int(space.n), int(space.start)):  # type: ignore[attr-defined]
            return f"{recorded} has other values than {space}"
    elif isinstance(space, spaces.MultiDiscrete):
        if not np.array_equal(recorded.nvec, space.nvec):  # type: ignore[attr-defined]
            return f"{recorded} has other values than {space}"
    elif recorded.shape != space.shape:
        shape = tuple(recorded.shape or ())
        # SB3 gives image models channel-first spaces; a dataset recorded from the raw env is channel-last
        transposed = len(shape) == 3 and (shape[2], shape[0], shape[1]) == tuple(space.shape or ())
        if not (isinstance(space, spaces.Box) and transposed):
            return f"its shape {recorded.shape} differs from {space.shape}"
    return None


def check_dataset_spaces(
    source: MinariSource, observation_space: gym.Space, action_space: gym.Space, name: str = "demonstrations"
) -> None:
    """
    Check the spaces a Minari dataset recorded against an environment's (a model's), before its episodes are read.

    Refused: another kind of space, other ``Dict`` keys, another shape (a channel-last image for a channel-first
    space is accepted), another ``Discrete`` size or ``MultiDiscrete`` sizes. Bounds and dtypes may differ: the data
    themselves are then checked by :func:`~sb3_forger.demonstrations.validate_demonstrations`.

    :param source: A :class:`minari.MinariDataset` or ``"minari:<dataset_id>"``.
    :param observation_space: The environment's observation space.
    :param action_space: The environment's action space.
    :param name: What the errors call the dataset.
    :raises ValueError: If a recorded space cannot hold the environment's data.
    """
    dataset = open_minari_dataset(source)
    for what, recorded, space in (
        ("observation", dataset.observation_space, observation_space),
        ("action", dataset.action_space, action_space),
    ):
        problem = _space_problem(recorded, space)
        if problem is not None:
            raise ValueError(
                f"{name}: the Minari dataset {dataset.id!r} was recorded with the {what} space {recorded} but the "
                f"environment's is {space} ({problem}): record it in the same environment and wrappers, or train in "
                "the environment it was recorded in (dataset.recover_environment())"
            )


def minari_source_to_store(source: MinariSource, episodes: List[Episode]) -> Union[str, List[Episode]]:
    """
    What a model keeps as its demonstrations source, so a saved model finds them again: ``"minari:<id>"`` for an id,
    and for a ``MinariDataset`` that is a whole dataset of the local root; the episodes otherwise (a filtered or
    split dataset, one opened from another folder).

    :param source: The Minari source given.
    :param episodes: Its episodes, as loaded.
    :return: The source to store.
    """
    if isinstance(source, str):
        return source
    local = os.path.join(minari_dataset_path(source.id), "data")
    whole = np.array_equal(np.asarray(source.episode_indices), np.arange(source.storage.total_episodes))
    same_folder = os.path.isdir(local) and os.path.samefile(local, os.fspath(source.storage.data_path))
    return f"{MINARI_PREFIX}{source.id}" if whole and same_folder else episodes


# ----------------------------------------------------------------------------------------------------------------
# Minari out
# ----------------------------------------------------------------------------------------------------------------


def _stack_info_values(values: List[Any]) -> Optional[Any]:
    """Per-step values of one info key as an array (or a dict of them), ``None`` when they do not stack."""
    if all(isinstance(value, Mapping) for value in values):
        keys = set(values[0])
        if not keys or any(set(value) != keys for value in values):
            return None
        stacked = {str(key): _stack_info_values([value[key] for value in values]) for key in values[0]}
        return None if any(item is None for item in stacked.values()) else stacked
    if all(isinstance(value, str) for value in values):
        return [str(value) for value in values]
    try:
        array = np.asarray(values)
    except ValueError:  # ragged
        return None
    return array if array.dtype.kind in "biuf" else None


def _stack_infos(infos: Sequence[Mapping]) -> Tuple[Dict[str, Any], List[str]]:
    """
    Infos of one episode as Minari stores them (one array per key), with the keys that cannot be stored.

    ``"TimeLimit.truncated"`` is left out: Minari's ``truncations`` hold it. A key that is missing from some steps,
    or whose values are not numbers, booleans, strings or dicts of them with one shape, is dropped.
    """
    if not infos:
        return {}, []
    keys = [key for key in infos[0] if key != TRUNCATION_KEY]
    stacked: Dict[str, Any] = {}
    dropped = sorted({str(key) for info in infos for key in info if key != TRUNCATION_KEY} - set(map(str, keys)))
    for key in keys:
        values = [info.get(key, _MISSING) for info in infos]
        array = None if any(value is _MISSING for value in values) else _stack_info_values(values)
        if array is None:
            dropped.append(str(key))
        else:
            stacked[str(key)] = array
    return stacked, sorted(set(dropped))


_MISSING = object()


@contextlib.contextmanager
def _quiet_minari() -> Iterator[None]:
    """Minari's warnings about metadata left unset (author, e-mail, code link): they are optional here."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r"`(author|author_email|code_permalink)` is set to None", category=UserWarning
        )
        yield


def _hidden_path(parent: str, base: str, what: str) -> str:
    # a hidden name: minari.list_local_datasets() skips folders starting with "."
    return os.path.join(parent, f".{base}.{what}-{uuid.uuid4().hex[:8]}")


def save_minari_dataset(
    episodes: Sequence[Episode],
    dataset_id: str,
    observation_space: gym.Space,
    action_space: gym.Space,
    env: Optional[gym.Env] = None,
    metadata: Optional[Dict[str, Any]] = None,
    ref_min_score: Optional[float] = None,
    ref_max_score: Optional[float] = None,
    num_episodes_average_score: Optional[int] = None,
    algorithm_name: Optional[str] = None,
    description: Optional[str] = None,
    author: Optional[str] = None,
    author_email: Optional[str] = None,
    code_permalink: Optional[str] = None,
    overwrite: bool = False,
) -> Any:
    """
    Write episodes as a dataset of the local Minari root (``minari.create_dataset_from_buffers``, HDF5, images
    stored raw rather than JPEG-encoded so the data stay exact).

    Each episode's last step is a termination when :attr:`Episode.terminated` is set and a truncation otherwise.
    Infos are stored one row per action (recorded in ``metadata["infos_rows"]``); ``"TimeLimit.truncated"`` is left
    to the truncation flags and keys that Minari cannot store are dropped (listed in ``metadata["infos_dropped"]``).
    ``metadata`` goes under the dataset metadata's ``"sb3_forger"`` key. ``ref_min_score`` and ``ref_max_score`` are
    given together or not at all (``minari.get_normalized_score`` needs both).

    A dataset that exists is replaced only with ``overwrite=True``, and only once the new one is written.

    :param episodes: The episodes (validated against the spaces first).
    :param dataset_id: ``(namespace/)name-v<version>``.
    :param observation_space: The observation space recorded in the dataset.
    :param action_space: The action space recorded in the dataset (the discrete one for relabelled episodes).
    :param env: The environment, whose spec Minari records (``dataset.recover_environment()``), or ``None``.
    :param metadata: JSON-serialisable metadata, stored under ``"sb3_forger"``.
    :param ref_min_score: Mean return of a random policy (for ``minari.get_normalized_score``).
    :param ref_max_score: Mean return of an expert.
    :param num_episodes_average_score: Episodes the reference scores were averaged over.
    :param algorithm_name: Minari's ``algorithm_name`` (how the data were made).
    :param description: Minari's ``description``.
    :param author: Minari's ``author``.
    :param author_email: Minari's ``author_email``.
    :param code_permalink: Minari's ``code_permalink``.
    :param overwrite: Whether to replace an existing dataset of that id.
    :return: The new :class:`minari.MinariDataset`.
    """
    from sb3_forger.common.json_utils import to_jsonable
    from sb3_forger.demonstrations import validate_demonstrations

    minari = _import_minari()
    from minari.data_collector import EpisodeBuffer

    episodes = list(episodes)
    validate_demonstrations(episodes, observation_space, action_space, cast=False, name="episodes")
    if (ref_min_score is None) != (ref_max_score is None):
        raise ValueError("give ref_min_score and ref_max_score together (or neither): Minari normalises with both")
    folder = minari_dataset_path(dataset_id)
    if os.path.lexists(folder) and not overwrite:
        raise FileExistsError(
            f"the Minari dataset {dataset_id!r} already exists ({folder}): choose another id (or version) or pass "
            "overwrite=True (--overwrite)"
        )
    block = dict(metadata or {})
    block["infos_rows"] = INFOS_PER_ACTION
    buffers = []
    dropped: set = set()
    for episode in episodes:
        n_acts = len(episode)
        last = np.arange(n_acts) == n_acts - 1
        infos: Dict[str, Any] = {}
        if episode.infos is not None:
            infos, lost = _stack_infos(list(episode.infos))
            dropped.update(lost)
        buffers.append(
            EpisodeBuffer(
                observations=episode.obs,
                actions=episode.acts,
                rewards=np.asarray(episode.rews, dtype=np.float32),
                terminations=last & episode.terminated,
                truncations=last & (not episode.terminated),
                infos=infos or None,
            )
        )
    block["infos_dropped"] = sorted(dropped)
    parent, base = os.path.split(folder)
    backup = _hidden_path(parent, base, "old") if os.path.lexists(folder) else None
    if backup is not None:
        os.replace(folder, backup)
    scores: Dict[str, Any] = {}
    if ref_min_score is not None:
        scores = {"ref_min_score": float(ref_min_score), "ref_max_score": float(ref_max_score)}  # type: ignore[arg-type]
        if num_episodes_average_score is not None:
            scores["num_episodes_average_score"] = int(num_episodes_average_score)
    try:
        with _quiet_minari():
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                env=env,
                eval_env=env,
                algorithm_name=algorithm_name or "sb3_forger",
                author=author,
                author_email=author_email,
                code_permalink=code_permalink,
                observation_space=observation_space,
                action_space=action_space,
                description=description or f"{len(episodes)} episodes written by sb3_forger",
                jpeg_encoding=False,
            )
        # set here rather than through create_dataset_from_buffers, which keeps them only when it has an env
        dataset.storage.update_metadata({METADATA_KEY: to_jsonable(block), **scores})
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        if backup is not None:
            os.replace(backup, folder)
        raise
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)
    return dataset


def reference_scores(
    env_id: str,
    env_kwargs: Optional[Dict[str, Any]],
    n_episodes: int,
    expert: Optional[str] = None,
    expert_algo: Optional[str] = None,
    seed: Optional[int] = 0,
) -> Tuple[float, float]:
    """
    Minari's reference scores of an environment: the mean return of uniformly random actions and of the noise-free
    expert (the preset's scripted one, or a saved model), each over ``n_episodes`` episodes from a reset seeded with
    ``seed``.

    :param env_id: Registered id (see :func:`sb3_forger.tiers.resolve_env`).
    :param env_kwargs: Its ``gym.make`` keyword arguments.
    :param n_episodes: Episodes per policy (at least 1).
    :param expert: Path of a saved Stable-Baselines3 model, or ``None`` for the preset's expert.
    :param expert_algo: Its algorithm.
    :param seed: Seed of the first reset, of the random actions and of the expert.
    :return: ``(ref_min_score, ref_max_score)``.
    """
    from sb3_forger.tiers import make_env, resolve_env

    if n_episodes < 1:
        raise ValueError(f"reference scores need at least 1 episode, got {n_episodes}")
    _, _, preset = resolve_env(env_id)
    environment = make_env(env_id, env_kwargs)
    try:
        random_returns = [
            episode.episode_return
            for episode in collect_episodes(environment, lambda obs: environment.action_space.sample(), n_episodes, seed=seed)
        ]
        if expert is not None:
            from sb3_forger.experts import SB3ModelExpert

            policy: Any = SB3ModelExpert(expert, algo=expert_algo)
        else:
            if preset is None:
                raise ValueError(f"There is no scripted expert for {env_id}: pass a saved Stable-Baselines3 model")
            policy = preset.expert(environment, seed)
        expert_returns = [episode.episode_return for episode in collect_episodes(environment, policy, n_episodes, seed=seed)]
    finally:
        environment.close()
    return float(np.mean(random_returns)), float(np.mean(expert_returns))


def collect_minari_dataset(
    env: str,
    dataset_id: str,
    n_episodes: int,
    quality: Optional[str] = None,
    return_range: Optional[Tuple[float, float]] = None,
    noise: str = "epsilon",
    expert: Optional[str] = None,
    expert_algo: Optional[str] = None,
    discretize: Optional[str] = None,
    seed: Optional[int] = 0,
    max_tries: Optional[int] = None,
    ref_episodes: int = 10,
    overwrite: bool = False,
    progress_bar: bool = False,
) -> Tuple[Any, Dict[str, Any]]:
    """
    Record a tier as :func:`sb3_forger.tiers.collect_demonstrations` does and write it as a Minari dataset.

    The dataset's metadata holds, under ``"sb3_forger"``, what the ``.npz`` / imitation formats record (env id and
    kwargs, expert, noise, tier and band, the summary and each episode's return, discretizer, seed, versions), with
    ``storage`` ``"minari"``; Minari's own keys hold the env spec, ``algorithm_name`` (the expert) and, unless
    ``ref_episodes`` is 0, ``ref_min_score`` / ``ref_max_score`` from :func:`reference_scores`. The id, the Minari
    root and an existing dataset are checked before anything is recorded; nothing is written unless every episode was.

    :param env: Environment id (see :func:`sb3_forger.tiers.resolve_env`).
    :param dataset_id: ``(namespace/)name-v<version>`` in the local Minari root.
    :param n_episodes: Number of episodes.
    :param quality: ``"high"``, ``"medium"`` or ``"low"``.
    :param return_range: An explicit ``(low, high)`` return band.
    :param noise: Noise mode (see :class:`sb3_forger.tiers.NoisyExpert`).
    :param expert: Path of a saved Stable-Baselines3 model instead of the scripted expert.
    :param expert_algo: Its algorithm.
    :param discretize: Name of a nearest-action discretizer (the dataset then records its ``Discrete`` action space).
    :param seed: Seed of the recording and of the reference scores.
    :param max_tries: Most episodes to record.
    :param ref_episodes: Episodes per policy for the reference scores (0: none recorded).
    :param overwrite: Whether to replace an existing dataset of that id.
    :param progress_bar: Whether to show a progress bar.
    :return: The :class:`minari.MinariDataset` and the ``"sb3_forger"`` metadata.
    """
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.tiers import collect_demonstrations, make_env, read_metadata

    check_dataset_id(dataset_id, "--dataset-id")
    if not isinstance(ref_episodes, (int, np.integer)) or isinstance(ref_episodes, bool) or ref_episodes < 0:
        raise ValueError(f"ref_episodes must be an integer >= 0, got {ref_episodes!r}")
    folder = minari_dataset_path(dataset_id)  # imports Minari, and creates the root, before any recording
    if os.path.lexists(folder) and not overwrite:
        raise FileExistsError(
            f"the Minari dataset {dataset_id!r} already exists ({folder}): choose another id (or version) or pass --overwrite"
        )
    root = minari_root()
    if not os.access(root, os.W_OK | os.X_OK):
        raise PermissionError(f"the Minari root {root} is not writable: set MINARI_DATASETS_PATH to a writable folder")
    work = tempfile.mkdtemp(dir=root, prefix=".sb3_forger-", suffix=".tmp")
    try:
        path, _ = collect_demonstrations(
            env,
            os.path.join(work, "demos.npz"),
            n_episodes,
            quality=quality,
            return_range=return_range,
            noise=noise,
            expert=expert,
            expert_algo=expert_algo,
            discretize=discretize,
            seed=seed,
            max_tries=max_tries,
            fmt="npz",
            progress_bar=progress_bar,
        )
        episodes = load_demonstrations(path)
        metadata = read_metadata(path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    metadata["storage"] = "minari"
    metadata["dataset_id"] = dataset_id
    environment = make_env(metadata["env_id"], metadata["env_kwargs"])
    try:
        action_space = environment.action_space
        if metadata.get("discretizer"):
            action_space = spaces.Discrete(int(metadata["discretizer"]["n_actions"]))
        scores: Dict[str, Any] = {}
        if ref_episodes:
            ref_min, ref_max = reference_scores(
                metadata["env_id"],
                metadata["env_kwargs"],
                int(ref_episodes),
                expert=expert,
                expert_algo=expert_algo,
                seed=seed,
            )
            scores = {"ref_min_score": ref_min, "ref_max_score": ref_max, "num_episodes_average_score": int(ref_episodes)}
            metadata["ref_scores"] = {
                "ref_min_score": "mean return of uniformly random actions",
                "ref_max_score": f"mean return of the noise-free expert {metadata['expert']}",
                "episodes": int(ref_episodes),
                "seed": seed,
            }
        band = metadata.get("return_band")
        band_text = f" with returns in [{band[0]:g}, {band[1]:g}]" if band else ""
        dataset = save_minari_dataset(
            episodes,
            dataset_id,
            environment.observation_space,
            action_space,
            env=environment,
            metadata=metadata,
            algorithm_name=str(metadata["expert"]),
            description=(
                f"{metadata['n_episodes']} {metadata['env_id']} episodes of the {metadata.get('tier') or 'untiered'} tier"
                f"{band_text}: {metadata['expert']} with {noise!r} noise, recorded by sb3-forger collect-demos"
            ),
            overwrite=overwrite,
            **scores,
        )
    finally:
        environment.close()
    return dataset, dataset.storage.metadata[METADATA_KEY]


def describe_minari_dataset(source: MinariSource) -> Dict[str, Any]:
    """
    What ``sb3-forger inspect-demos minari:<id>`` prints: the ``"sb3_forger"`` metadata (if the dataset has it),
    ``episode_returns`` (recomputed from the rewards when the stored list does not cover the dataset) and the main
    Minari keys under ``"minari"``, with the normalised mean return when the reference scores are known.

    :param source: A :class:`minari.MinariDataset` or ``"minari:<dataset_id>"``.
    :return: The metadata.
    """
    dataset = open_minari_dataset(source)
    raw = dataset.storage.metadata
    described: Dict[str, Any] = dict(_sb3_forger_metadata(dataset) or {})
    returns = described.get("episode_returns")
    whole = np.array_equal(np.asarray(dataset.episode_indices), np.arange(dataset.storage.total_episodes))
    if not (whole and isinstance(returns, list) and len(returns) == dataset.total_episodes):
        returns = [float(np.sum(episode.rewards, dtype=np.float64)) for episode in dataset.iterate_episodes()]
    described["episode_returns"] = returns
    minari_keys: Dict[str, Any] = {
        "dataset_id": dataset.id,
        "data_path": os.fspath(dataset.storage.data_path),
        "total_episodes": dataset.total_episodes,
        "total_steps": dataset.total_steps,
        "observation_space": str(dataset.observation_space),
        "action_space": str(dataset.action_space),
        "env_spec": dataset.env_spec.id if dataset.env_spec is not None else None,
    }
    for key in (
        "minari_version",
        "data_format",
        "algorithm_name",
        "ref_min_score",
        "ref_max_score",
        "num_episodes_average_score",
    ):
        if key in raw:
            minari_keys[key] = raw[key]
    if raw.get("ref_min_score") is not None and raw.get("ref_max_score") is not None and returns:
        minari = _import_minari()
        minari_keys["normalized_return_mean"] = float(np.mean(minari.get_normalized_score(dataset, np.asarray(returns))))
    described["minari"] = minari_keys
    return described
