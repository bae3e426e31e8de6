"""Plain-JSON records: numpy values converted, and the library versions that fix a result."""

import sys
from typing import Any, Callable, Dict, Mapping, Optional

import gymnasium as gym
import numpy as np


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
