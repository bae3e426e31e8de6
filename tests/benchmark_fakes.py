"""Stand-ins for ``execute_run`` that the runner's worker processes can import (they must be module-level)."""

import os
import time
from typing import Any, Dict, Optional

from sb3_forger.benchmark.grids import RunSpec
from sb3_forger.benchmark.runner import RUN_FORMAT


def fake_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """A record whose return is 100 * seed + budget / 100, without training anything."""
    if spec.cell.method == "dqfd" and spec.seed == 1:
        raise RuntimeError("this run fails on purpose")
    value = 100.0 * spec.seed + spec.cell.budget / 100
    return {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "method": spec.cell.method,
        "seed": spec.seed,
        "curve": [{"timesteps": 0, "returns": [value], "mean": value}],
        "final_return": value,
    }


def dying_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """Like :func:`fake_execute`, but the process of seed 1 dies without a word (exit code 3)."""
    if spec.seed == 1:
        os._exit(3)
    return fake_execute(spec, data_dir)


def sleeping_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """A run that takes a minute."""
    time.sleep(60)
    return fake_execute(spec, data_dir)
