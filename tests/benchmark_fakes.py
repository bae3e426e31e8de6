"""Stand-ins for ``execute_run`` that the runner's worker processes can import (they must be module-level)."""

import os
import signal
import time
from typing import Any, Dict, Optional

from harness.grids import RunSpec
from harness.runner import RUN_FORMAT


def fake_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """
    A record whose return is 100 * seed + budget / 100, without training anything; methods that imitate also report
    an agreement of 0.5, as finished runs of theirs do.
    """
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
        **({"agreement_after_imitation": 0.5} if spec.cell.demos is not None else {}),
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


def record_pid(spec: RunSpec, folder: Optional[str]) -> None:
    """Write this process's id to ``<folder>/seed<k>.pid`` (atomically: a test polls for it)."""
    if folder is None:
        raise ValueError("pass the folder of the pid files as data_dir")
    path = os.path.join(folder, f"seed{spec.seed}.pid")
    with open(path + ".tmp", "w") as file:
        file.write(str(os.getpid()))
    os.replace(path + ".tmp", path)


def pid_recording_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """
    Seed 0: the record of :func:`fake_execute` at once. Other seeds: write the process id into the folder given as
    ``data_dir`` (see :func:`record_pid`), then take a minute.
    """
    if spec.seed == 0:
        return fake_execute(spec, data_dir)
    record_pid(spec, data_dir)
    time.sleep(60)
    return fake_execute(spec, data_dir)


def sigterm_ignoring_execute(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """A run that ignores SIGTERM, then records its process id like :func:`pid_recording_execute` and takes a minute."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    record_pid(spec, data_dir)
    time.sleep(60)
    return fake_execute(spec, data_dir)
