"""
Writing demonstrations as `Minari <https://minari.farama.org>`_ datasets.

:func:`save_minari_dataset` writes episodes as a Minari dataset; :func:`collect_minari_dataset` records a tier
(``sb3-forger collect-demos --format minari --dataset-id ns/name-v0``) with the tier's metadata under the
``"sb3_forger"`` key of the dataset's metadata and ``ref_min_score`` / ``ref_max_score`` (the mean returns of a random
policy and of the noise-free expert), so that ``minari.get_normalized_score`` works. Reading them is
:mod:`sb3_forger.demonstrations.minari`'s job. Minari's ``DataCollector`` (which needs jax) is not used.
"""

import contextlib
import os
import shutil
import tempfile
import threading
import warnings
from collections.abc import Mapping
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.common.checks import check_range
from sb3_forger.common.files import folder_written_atomically
from sb3_forger.demonstrations import TRUNCATION_KEY, Episode
from sb3_forger.demonstrations.minari import (
    INFOS_PER_ACTION,
    METADATA_KEY,
    _import_minari,
    check_dataset_id,
    minari_dataset_path,
    minari_root,
)
from sb3_forger.experts.rollouts import collect_episodes

__all__ = ["collect_minari_dataset", "reference_scores", "save_minari_dataset"]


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


_ROOT_VARIABLE = "MINARI_DATASETS_PATH"
_ROOT_LOCK = threading.Lock()


@contextlib.contextmanager
def _minari_root_at(root: str) -> Iterator[None]:
    """
    Minari's root moved to ``root`` for the block: Minari writes a new dataset only into its root, which it reads from
    ``$MINARI_DATASETS_PATH`` at each call. The variable is the process's, so the writes of this module take turns.
    """
    with _ROOT_LOCK:
        before = os.environ.get(_ROOT_VARIABLE)
        os.environ[_ROOT_VARIABLE] = root
        try:
            yield
        finally:
            if before is None:
                del os.environ[_ROOT_VARIABLE]
            else:
                os.environ[_ROOT_VARIABLE] = before


def _ensure_namespace(dataset_id: str) -> None:
    """Create the namespace of ``dataset_id`` in the local Minari root, as ``create_dataset_from_buffers`` does."""
    from minari.namespace import create_namespace, list_local_namespaces

    namespace = dataset_id.rpartition("/")[0]
    if namespace and namespace not in list_local_namespaces():
        create_namespace(namespace)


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

    The dataset is written with :func:`~sb3_forger.common.files.folder_written_atomically`: under a hidden name
    beside its folder (which Minari's listings skip), then moved into place complete, so a reader never sees a partial
    dataset. One that exists is replaced only with ``overwrite=True``, and only once the new one is written. Minari
    writes only into its root, so ``$MINARI_DATASETS_PATH`` points into the hidden folder while it does: the variable
    is the process's, and another thread using Minari at that moment would see that root.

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
    scores: Dict[str, Any] = {}
    if ref_min_score is not None:
        scores = {"ref_min_score": float(ref_min_score), "ref_max_score": float(ref_max_score)}  # type: ignore[arg-type]
        if num_episodes_average_score is not None:
            scores["num_episodes_average_score"] = int(num_episodes_average_score)
    with folder_written_atomically(folder, overwrite=overwrite) as built:
        # Minari writes <root>/<id>/data (and the namespace's metadata) under a root of its own inside the temporary
        # folder; only the data folder is kept
        scratch = built / "root"
        with _quiet_minari(), _minari_root_at(os.fspath(scratch)):
            written = minari.create_dataset_from_buffers(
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
            written.storage.update_metadata({METADATA_KEY: to_jsonable(block), **scores})
        os.rename(scratch.joinpath(*dataset_id.split("/"), "data"), built / "data")
        shutil.rmtree(scratch)
        _ensure_namespace(dataset_id)
    return minari.load_dataset(dataset_id)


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

    :param env_id: Registered id (see :func:`sb3_forger.datasets.presets.resolve_env`).
    :param env_kwargs: Its ``gym.make`` keyword arguments.
    :param n_episodes: Episodes per policy (at least 1).
    :param expert: Path of a saved Stable-Baselines3 model, or ``None`` for the preset's expert.
    :param expert_algo: Its algorithm.
    :param seed: Seed of the first reset, of the random actions and of the expert.
    :return: ``(ref_min_score, ref_max_score)``.
    """
    from sb3_forger.datasets.presets import resolve_env
    from sb3_forger.envs.discretized import make_env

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
    Record a tier as :func:`sb3_forger.datasets.tiers.collect_demonstrations` does and write it as a Minari dataset.

    The dataset's metadata holds, under ``"sb3_forger"``, what the ``.npz`` / imitation formats record (env id and
    kwargs, expert, noise, tier and band, the summary and each episode's return, discretizer, seed, versions), with
    ``storage`` ``"minari"``; Minari's own keys hold the env spec, ``algorithm_name`` (the expert) and, unless
    ``ref_episodes`` is 0, ``ref_min_score`` / ``ref_max_score`` from :func:`reference_scores`. The id, the Minari
    root and an existing dataset are checked before anything is recorded; nothing is written unless every episode was.

    :param env: Environment id (see :func:`sb3_forger.datasets.presets.resolve_env`).
    :param dataset_id: ``(namespace/)name-v<version>`` in the local Minari root.
    :param n_episodes: Number of episodes.
    :param quality: ``"high"``, ``"medium"`` or ``"low"``.
    :param return_range: An explicit ``(low, high)`` return band.
    :param noise: Noise mode (see :class:`sb3_forger.experts.noise.NoisyExpert`).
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
    from sb3_forger.datasets.storage import read_metadata
    from sb3_forger.datasets.tiers import collect_demonstrations
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.envs.discretized import make_env

    check_dataset_id(dataset_id, "--dataset-id")
    check_range("ref_episodes", ref_episodes, 0, None, "an integer >= 0 (episodes of the reference policy)", integer=True)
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
