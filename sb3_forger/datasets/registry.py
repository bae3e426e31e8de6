"""
Named demonstration datasets, recorded on first use.

A name such as ``"lunarlander-high"`` stands for a dataset of one quality tier of a preset environment (see
:mod:`sb3_forger.datasets.tiers`): the scripted expert with noise, the episodes whose return falls in the tier's band, and,
for continuous experts, actions relabelled by the preset's discretizer. :func:`ensure_dataset` returns the path of
the dataset in the data directory and records it there first if it is missing, so a hyperparameter file or a
benchmark that names its demonstrations works on a fresh machine, and :func:`load` returns its episodes:
``ForgERDQN(..., demonstrations=sb3_forger.datasets.load("lunarlander-high"))``. Names are resolved here, by the
zoo and by the CLI; the algorithms take episodes or paths only.

The data directory is ``$SB3_FORGER_DATA`` if set, else ``~/.cache/sb3_forger/demonstrations``. Datasets are
stored in sb3_forger's ``.npz`` format (readable with or without imitation) beside a ``.json`` metadata file.
"""

import dataclasses
import os
from typing import Dict, List, Optional

from sb3_forger.common.type_aliases import PathType
from sb3_forger.datasets.presets import ENV_PRESETS, QUALITIES
from sb3_forger.datasets.storage import dataset_paths
from sb3_forger.datasets.tiers import collect_demonstrations
from sb3_forger.demonstrations import Episode, load_demonstrations

__all__ = ["DATASETS", "DatasetSpec", "data_dir", "dataset_path", "ensure_dataset", "is_dataset_name", "load"]

DATA_DIR_VARIABLE = "SB3_FORGER_DATA"


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """
    How a named dataset is recorded.

    :param name: Dataset name (``"<preset>-<quality>"``, lower case).
    :param env: Preset environment name (a key of :data:`sb3_forger.datasets.presets.ENV_PRESETS`).
    :param quality: ``"high"``, ``"medium"`` or ``"low"``.
    :param n_episodes: Number of episodes.
    :param discretize: Discretizer that relabels the expert's continuous actions, or ``None``.
    :param seed: Seed of the recording.
    """

    name: str
    env: str
    quality: str
    n_episodes: int
    discretize: Optional[str] = None
    seed: int = 0


# CarRacing episodes are 96x96x3 images and slow to record: fewer of them
_EPISODES = {"CarRacing": 10}
_DISCRETIZER = {"CarRacing": "car-racing-4"}
DATASETS: Dict[str, DatasetSpec] = {
    f"{preset.name.lower()}-{quality}": DatasetSpec(
        name=f"{preset.name.lower()}-{quality}",
        env=preset.name,
        quality=quality,
        n_episodes=_EPISODES.get(preset.name, 20),
        discretize=_DISCRETIZER.get(preset.name, preset.discretizer),
    )
    for preset in ENV_PRESETS.values()
    for quality in QUALITIES
}
"""Every preset environment in every quality tier: ``cartpole-high``, ..., ``lunarlandercontinuous-low``
(relabelled to the 4 LunarLander actions), ``carracing-high`` (relabelled to ``car-racing-4``), ...,
``crafterobtaindiamond-low`` (``Dict`` observations with the inventory vector, infos with the inventories and
achievements, 3000-step episodes), ``craftersymbolicobtaindiamond-high`` .. ``-low`` (the same expert and bands on the
symbolic observation)."""


def is_dataset_name(source: object) -> bool:
    """Whether ``source`` is the name of a registered dataset."""
    return isinstance(source, str) and source in DATASETS


def data_dir() -> str:
    """The directory of recorded datasets: ``$SB3_FORGER_DATA`` or ``~/.cache/sb3_forger/demonstrations``."""
    return os.path.abspath(
        os.path.expanduser(os.environ.get(DATA_DIR_VARIABLE) or os.path.join("~", ".cache", "sb3_forger", "demonstrations"))
    )


def _spec(name: str) -> DatasetSpec:
    if name not in DATASETS:
        raise ValueError(f"Unknown dataset {name!r}: choose one of {', '.join(sorted(DATASETS))}, or give a path")
    return DATASETS[name]


def dataset_path(name: str, directory: Optional[PathType] = None) -> str:
    """
    Where a named dataset lives (whether or not it was recorded yet).

    :param name: A key of :data:`DATASETS`.
    :param directory: Data directory (default :func:`data_dir`).
    :return: Absolute path of its ``.npz`` file.
    """
    spec = _spec(name)
    root = os.fspath(directory) if directory is not None else data_dir()
    return os.path.abspath(dataset_paths(os.path.join(root, spec.name), "npz")[0])


def ensure_dataset(name: str, directory: Optional[PathType] = None, progress_bar: bool = False) -> str:
    """
    The path of a named dataset, recorded first if it is missing.

    Recording is atomic: an interrupted recording leaves nothing behind, and when two processes record the same
    dataset at once the first one to finish wins.

    :param name: A key of :data:`DATASETS`.
    :param directory: Data directory (default :func:`data_dir`).
    :param progress_bar: Whether to show the recording's progress.
    :return: Absolute path of its ``.npz`` file.
    """
    spec = _spec(name)
    path = dataset_path(name, directory)
    if not os.path.exists(path):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        try:
            collect_demonstrations(
                spec.env,
                path,
                spec.n_episodes,
                quality=spec.quality,
                discretize=spec.discretize,
                seed=spec.seed,
                fmt="npz",
                progress_bar=progress_bar,
            )
        except FileExistsError:
            if not os.path.exists(path):
                raise
    return path


def load(name: str, directory: Optional[PathType] = None, progress_bar: bool = False) -> List[Episode]:
    """
    The episodes of a named dataset, recorded first if it is missing: ``ForgERDQN(..., demonstrations=load(name))``.

    Pass :func:`ensure_dataset`'s path instead to have a saved model refer to the file rather than carry the episodes.

    :param name: A key of :data:`DATASETS`, e.g. ``"lunarlander-low"``.
    :param directory: Data directory (default :func:`data_dir`).
    :param progress_bar: Whether to show the recording's progress.
    :return: The episodes.
    """
    return load_demonstrations(ensure_dataset(name, directory, progress_bar=progress_bar))
