"""Type aliases shared by the package."""

import os
from typing import Dict, Union

import torch as th

#: a file or folder path
PathType = Union[str, "os.PathLike[str]"]
#: a batch of observations on the torch device: one tensor, or one per key of a ``Dict`` space
TensorObs = Union[th.Tensor, Dict[str, th.Tensor]]
