"""
Demonstration datasets: the :class:`Episode` type, reading and writing (``.npz``, imitation folders, Minari), and
validation against an agent's spaces. This package imports only :mod:`sb3_forger.common` (and, when a file of that
kind is read, HuggingFace ``datasets`` or Minari); recording episodes is :mod:`sb3_forger.experts`'s job.

A demonstration dataset is a list of :class:`Episode`. Each episode is *aligned*: ``obs[t]`` is the observation in
which ``acts[t]`` was taken and ``rews[t]`` is the reward that followed, so ``obs`` has one more entry than ``acts``
(``obs[T]`` is the observation after the last action). This is the layout of imitation's ``TrajectoryWithRew``,
which can be used directly. Files are read without unpickling anything unless
``load_demonstrations(..., trust_pickle=True)`` (see ``docs/security.md``).
"""

from sb3_forger.demonstrations.episode import TRUNCATION_KEY, Episode, demonstrations_summary
from sb3_forger.demonstrations.errors import DemonstrationFileError, PickleRequiredError
from sb3_forger.demonstrations.serialization import NPZ_FORMAT, load_demonstrations, save_demonstrations_npz
from sb3_forger.demonstrations.validation import match_image_layout, validate_demonstrations

__all__ = [
    "NPZ_FORMAT",
    "TRUNCATION_KEY",
    "DemonstrationFileError",
    "Episode",
    "PickleRequiredError",
    "demonstrations_summary",
    "load_demonstrations",
    "match_image_layout",
    "save_demonstrations_npz",
    "validate_demonstrations",
]
