"""
Dataset files and their metadata: :func:`write_dataset` stores episodes atomically (an imitation folder or a
``.npz`` file) with a metadata JSON (``metadata.json`` inside the folder, ``<name>.json`` beside the file).
"""

import importlib.util
import json
import os
import warnings
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from sb3_forger.common.files import folder_written_atomically, write_file_atomically
from sb3_forger.common.json_utils import to_jsonable
from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations import TRUNCATION_KEY, Episode, demonstrations_summary, save_demonstrations_npz

METADATA_FILE = "metadata.json"
METADATA_FORMAT = "sb3_forger.demonstrations.metadata/1"


# ----------------------------------------------------------------------------------------------------------------
# Dataset files and metadata
# ----------------------------------------------------------------------------------------------------------------


def _imitation_available() -> bool:
    if importlib.util.find_spec("imitation") is None:
        return False
    try:
        import imitation.data.serialize  # noqa: F401
    except ImportError:
        return False
    return True


def dataset_paths(out: PathType, fmt: str) -> Tuple[str, str]:
    """
    Where a dataset and its metadata go.

    :param out: Requested output path (a ``.npz`` suffix is added for ``fmt="npz"`` when missing).
    :param fmt: ``"imitation"`` or ``"npz"``.
    :return: ``(dataset path, metadata path)``: ``(out, out/metadata.json)`` for imitation,
        ``(out.npz, out.json)`` for npz.
    """
    out = os.fspath(out)
    if fmt == "imitation":
        if out.endswith(".npz"):
            raise ValueError(f"{out!r}: the imitation format writes a folder; drop the .npz suffix or use format 'npz'")
        return out, os.path.join(out, METADATA_FILE)
    if fmt == "npz":
        data = out if out.endswith(".npz") else out + ".npz"
        return data, data[: -len(".npz")] + ".json"
    raise ValueError(f"Unknown dataset format {fmt!r}: choose 'imitation' or 'npz'")


def choose_format(fmt: str, out: str, dict_obs: bool = False) -> str:
    """The storage format of ``fmt`` (``"auto"`` resolved) for a dataset at ``out`` (with ``Dict`` observations?)."""
    if dict_obs:
        if fmt == "imitation":
            raise ValueError(
                "format 'imitation' cannot store Dict observations (imitation's dataset serialisation rejects DictObs): "
                "use format 'npz' (--format npz) instead"
            )
        if fmt == "auto":
            return "npz"
    if fmt == "auto":
        if os.fspath(out).endswith(".npz"):
            return "npz"
        if _imitation_available():
            return "imitation"
        warnings.warn(
            "imitation is not installed (or imitation.data.serialize fails to import): writing the dataset in "
            "sb3_forger's .npz format instead (pip install sb3-forger[demos] for the imitation format)",
            stacklevel=3,
        )
        return "npz"
    if fmt == "imitation" and not _imitation_available():
        raise ImportError(
            "format 'imitation' needs the imitation package (pip install sb3-forger[demos]); use format 'npz' "
            "(sb3_forger's own .npz format, readable without imitation) instead"
        )
    return fmt


def episodes_to_trajectories(episodes: Sequence[Episode]) -> List[Any]:
    """
    Convert episodes to imitation ``TrajectoryWithRew``.

    The infos are kept (the last one carries ``"TimeLimit.truncated"``): imitation's ``terminal`` is ``True``
    for any ended episode, truncated or not, and the info is what tells them apart on load.

    :param episodes: Episodes (ended, as recorded by :func:`~sb3_forger.experts.rollouts.collect_episodes`).
    :return: The trajectories.
    """
    from imitation.data.types import DictObs, TrajectoryWithRew

    trajectories = []
    for episode in episodes:
        infos = list(episode.infos) if episode.infos is not None else [{} for _ in range(len(episode))]
        if infos and TRUNCATION_KEY not in infos[-1]:
            infos[-1] = {**infos[-1], TRUNCATION_KEY: not episode.terminated}
        obs = DictObs(episode.obs) if isinstance(episode.obs, dict) else episode.obs
        trajectories.append(
            TrajectoryWithRew(
                obs=obs, acts=episode.acts, infos=np.array(infos, dtype=object), terminal=True, rews=episode.rews
            )
        )
    return trajectories


def write_dataset(
    episodes: Sequence[Episode],
    out: PathType,
    metadata: Optional[Dict[str, Any]] = None,
    fmt: str = "auto",
    overwrite: bool = False,
) -> Tuple[str, str]:
    """
    Write a dataset and its metadata atomically.

    ``fmt="imitation"`` writes ``imitation.data.serialize.save``'s folder at ``out`` with ``metadata.json`` inside;
    ``fmt="npz"`` writes :func:`~sb3_forger.demonstrations.save_demonstrations_npz`'s file ``out.npz`` (with infos)
    and ``out.json`` beside it; ``"auto"`` picks imitation when it is installed and npz otherwise (with a warning),
    and npz for ``Dict`` observations, which imitation's format cannot store (``"imitation"`` raises a ``ValueError``
    for them). The imitation folder is written with :func:`~sb3_forger.common.files.folder_written_atomically` and
    the npz files with :func:`~sb3_forger.common.files.write_file_atomically` (the data, then the metadata), so a
    failure never leaves a partial file or folder. The metadata gets ``format``, ``storage`` and the dataset summary
    added.

    :param episodes: The episodes.
    :param out: Output path.
    :param metadata: Extra metadata (JSON-serialisable once numpy values are converted).
    :param fmt: ``"auto"``, ``"imitation"`` or ``"npz"``.
    :param overwrite: Whether to replace an existing dataset.
    :return: ``(dataset path, metadata path)``.
    """
    if not episodes:
        raise ValueError("no episodes to write")
    fmt = choose_format(fmt, os.fspath(out), dict_obs=isinstance(episodes[0].obs, dict))
    data_path, meta_path = dataset_paths(out, fmt)
    existing = [path for path in (data_path, meta_path) if os.path.lexists(path)]
    if existing and not overwrite:
        raise FileExistsError(
            f"{existing[0]!r} already exists: choose another output path or pass overwrite=True (--overwrite)"
        )
    meta = dict(metadata or {})
    meta.update(_summary_metadata(episodes))
    meta["format"] = METADATA_FORMAT
    meta["storage"] = fmt
    text = json.dumps(to_jsonable(meta), indent=2, sort_keys=True) + "\n"
    if fmt == "imitation":
        from imitation.data import serialize

        with folder_written_atomically(data_path, overwrite=overwrite) as built:
            _quiet_save(serialize, os.fspath(built), episodes_to_trajectories(episodes))
            (built / METADATA_FILE).write_text(text, encoding="utf-8")
    else:
        # the data first: a failure there leaves the old pair (data and metadata) as it was
        save_demonstrations_npz(episodes, data_path, include_infos=all(ep.infos is not None for ep in episodes))
        write_file_atomically(meta_path, lambda file: file.write(text.encode("utf-8")))
    return data_path, meta_path


def _quiet_save(serialize: Any, path: str, trajectories: List[Any]) -> None:
    """``serialize.save`` without HuggingFace datasets' per-save progress bars."""
    import datasets

    enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    try:
        serialize.save(path, trajectories)
    finally:
        if enabled:
            datasets.enable_progress_bars()


def _summary_metadata(episodes: Sequence[Episode]) -> Dict[str, Any]:
    summary = demonstrations_summary(episodes)
    returns = [episode.episode_return for episode in episodes]
    return {
        "n_episodes": int(summary["n_episodes"]),
        "n_transitions": int(summary["n_transitions"]),
        "n_terminated": int(summary["n_terminated"]),
        "n_truncated": int(summary["n_episodes"] - summary["n_terminated"]),
        "length_mean": summary["length_mean"],
        "return_mean": summary["return_mean"],
        "return_std": summary["return_std"],
        "return_min": summary["return_min"],
        "return_max": summary["return_max"],
        "episode_returns": returns,
    }


def read_metadata(path: PathType) -> Dict[str, Any]:
    """
    The metadata of a dataset written by :func:`write_dataset`.

    :param path: The dataset folder, the ``.npz`` file, or the metadata JSON itself.
    :return: The metadata dict.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        meta_path = os.path.join(path, METADATA_FILE)
    elif path.endswith(".json"):
        meta_path = path
    else:
        meta_path = (path[: -len(".npz")] if path.endswith(".npz") else path) + ".json"
    if not os.path.isfile(meta_path):
        raise FileNotFoundError(f"No metadata for {path!r} (looked for {meta_path!r})")
    with open(meta_path) as file:
        return json.load(file)


# ----------------------------------------------------------------------------------------------------------------
# End to end
# ----------------------------------------------------------------------------------------------------------------


def check_free(paths: Sequence[str], overwrite: bool) -> None:
    """Raise ``FileExistsError`` if one of ``paths`` exists and ``overwrite`` is off."""
    for path in paths:
        if os.path.lexists(path) and not overwrite:
            raise FileExistsError(f"{path!r} already exists: choose another output path or pass --overwrite")
