"""
Reading `Minari <https://minari.farama.org>`_ datasets as demonstrations.

:func:`load_minari_demonstrations` turns a :class:`minari.MinariDataset`, or ``"minari:<dataset_id>"`` (a dataset of
the local Minari root, ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``), into aligned :class:`Episode`.
:func:`~sb3_forger.demonstrations.load_demonstrations` and the algorithms' ``demonstrations=`` accept both forms.
Nothing is ever downloaded: fetch a remote dataset first with ``minari download <dataset_id>``. Writing them is
:mod:`sb3_forger.datasets.minari`'s job.

Minari 0.5.4 needs numpy >= 2 and Python >= 3.11: ``pip install "sb3-forger[minari]"`` (``minari[hdf5]``). Minari is
imported only when one of these functions runs.
"""

import os
import re
import sys
import warnings
from collections.abc import Mapping
from typing import Any, Dict, List, Optional, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.demonstrations.episode import TRUNCATION_KEY, Episode
from sb3_forger.demonstrations.errors import DemonstrationFileError

__all__ = [
    "MINARI_PREFIX",
    "check_dataset_id",
    "check_dataset_spaces",
    "describe_minari_dataset",
    "is_minari_source",
    "load_minari_demonstrations",
    "minari_dataset_path",
    "minari_root",
    "minari_source_to_store",
    "open_minari_dataset",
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
            "ForgERDQN needs a Discrete action space; map the actions first (e.g. sb3_forger.envs.discretize)"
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
