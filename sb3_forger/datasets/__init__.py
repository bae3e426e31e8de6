"""
Demonstration datasets of a chosen quality, with no downloads: environment presets (an environment, its scripted
expert and its return bands), the tier search that records episodes in a band, the dataset files and their metadata,
the named-dataset registry (``sb3_forger.datasets.load("lunarlander-low")``), Minari output, and the ``sb3-forger``
command line. This is where dataset names are resolved; the algorithms take episodes or paths.
"""

from sb3_forger.datasets.presets import ENV_PRESETS, QUALITIES, EnvPreset, resolve_env
from sb3_forger.datasets.registry import (
    DATA_DIR_VARIABLE,
    DATASETS,
    DatasetSpec,
    data_dir,
    dataset_path,
    ensure_dataset,
    is_dataset_name,
    load,
)
from sb3_forger.datasets.storage import read_metadata, write_dataset
from sb3_forger.datasets.tiers import BandNotReachedError, collect_demonstrations, collect_in_band

__all__ = [
    "DATASETS",
    "DATA_DIR_VARIABLE",
    "ENV_PRESETS",
    "QUALITIES",
    "BandNotReachedError",
    "DatasetSpec",
    "EnvPreset",
    "collect_demonstrations",
    "collect_in_band",
    "data_dir",
    "dataset_path",
    "ensure_dataset",
    "is_dataset_name",
    "load",
    "read_metadata",
    "resolve_env",
    "write_dataset",
]
