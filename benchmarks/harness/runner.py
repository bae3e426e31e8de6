"""
Run a benchmark grid: one JSON file per finished run, over a local process pool or a Ray cluster.

A run's file is written only when the run has finished, atomically (a temporary file renamed into place), by the
process that drives the grid; an interrupted grid loses only the runs in flight, and running the same command again
skips every run whose file exists with the same spec. A file whose stored spec differs (the grid was changed since)
stops the grid before any work, with the list of stale files, unless ``rerun_stale`` is set. A file without the
fields a finished run always has (only a header, an empty curve, no final return) counts as not done: it is rewritten.

Each local run's process dies with the process that drives the grid, even when that one is killed (``SIGKILL``), so
no orphaned run keeps a CPU busy beside the resumed grid; a ``SIGTERM`` stops the grid cleanly (see
:class:`GridTerminated`).
"""

import contextlib
import ctypes
import dataclasses
import datetime
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from concurrent.futures import FIRST_COMPLETED, Future, wait
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from harness.grids import RunSpec
from harness.methods import IMITATING_FAMILIES, METHODS, train_and_evaluate
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions, to_jsonable

__all__ = [
    "RUN_FORMAT",
    "GridStatus",
    "GridTerminated",
    "MeasurementFile",
    "execute_run",
    "grid_status",
    "default_data_dir",
    "print_outcome",
    "print_status",
    "run_grid",
    "run_path",
]

RUN_FORMAT = "sb3_forger.benchmark.run/1"
#: the folder that holds the ``harness`` package (``benchmarks/``)
HARNESS_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def default_data_dir(data_dir: Optional[str] = None) -> str:
    """
    The demonstrations folder of a benchmark script: ``data_dir`` (its ``--data-dir``), else ``$SB3_FORGER_DATA``,
    else ``benchmarks/demos``.
    """
    return data_dir or os.environ.get("SB3_FORGER_DATA") or os.path.join(HARNESS_ROOT, "demos")


class MeasurementFile:
    """
    The JSON results file of a measurement script (``benchmarks/crafter_*.py``): a header and the list of
    ``measurements`` so far, rewritten atomically after each one, so that a stopped script keeps what it measured.

    :param path: The file.
    :param header: What the measurements share (settings, seed, library versions).
    """

    def __init__(self, path: str, header: Dict[str, Any]) -> None:
        self.path = path
        self.result: Dict[str, Any] = {**header, "measurements": []}

    def add(self, measurement: Dict[str, Any]) -> None:
        """Append one measurement and rewrite the file."""
        self.result["measurements"].append(measurement)
        text = json.dumps(self.result, indent=1)
        write_file_atomically(self.path, lambda file: file.write(text.encode()))


def run_path(results_dir: str, spec: RunSpec) -> str:
    """Where the file of a run goes: ``<results_dir>/runs/<run_id>.json``."""
    return os.path.join(results_dir, "runs", spec.run_id + ".json")


def execute_run(spec: RunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """
    Train and evaluate one run and return its record (what its JSON file holds). Runs in a worker process.

    :param spec: The run.
    :param data_dir: Folder of the demonstration datasets.
    :return: The record.
    """
    warnings.filterwarnings("ignore")
    cell = spec.cell
    method = METHODS[cell.method]
    result = train_and_evaluate(
        method,
        cell.env,
        cell.demos,
        spec.seed,
        cell.budget,
        cell.eval_freq,
        cell.eval_episodes,
        data_dir=data_dir,
        overrides=dict(cell.overrides),
    )
    curve = result["curve"]
    return {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "grid": spec.grid,
        "experiment": cell.experiment,
        "env": cell.env,
        "demos": cell.demos,
        "method": cell.method,
        "method_label": method.label,
        "seed": spec.seed,
        "budget": cell.budget,
        "offline": method.offline,
        "config": to_jsonable(result["config"], other=repr),
        "demo_return": result["demo_return"],
        "curve": curve,
        "final_return": curve[-1]["mean"],
        **(
            {"agreement_after_imitation": result["agreement_after_imitation"]} if "agreement_after_imitation" in result else {}
        ),
        "mean_curve_return": float(sum(point["mean"] for point in curve) / len(curve)),
        "wall_seconds": result["wall_seconds"],
        "versions": library_versions(),
        "finished_at": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def _write_record(path: str, record: Dict[str, Any]) -> None:
    write_file_atomically(path, lambda file: file.write(json.dumps(record, indent=1).encode()))


@dataclasses.dataclass
class GridStatus:
    """
    Which runs of a grid are done, to do, or stale (a file exists with another spec).

    :param done: Runs with a complete, up-to-date file.
    :param todo: Runs without a file, or whose file is unreadable or incomplete (it is rewritten).
    :param stale: Runs whose file holds another spec (or another format).
    """

    done: List[RunSpec]
    todo: List[RunSpec]
    stale: List[RunSpec]


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_complete(record: Dict[str, Any], spec: Any) -> bool:
    """
    Whether a run file of this format holds what a finished run always writes, so that the report can use it.

    Every finished record has a finite ``final_return``; the learning-curve runs of :func:`execute_run` (a
    :class:`RunSpec`) also a non-empty ``curve``, from which the report draws, and those of methods that imitate
    (the ForgER family and BC, with demonstrations) the ``agreement_after_imitation`` the report sets side by side
    (runs written before it was measured are run again). Other specs (the Crafter runs, scored on a pool of
    evaluation episodes) have no curve.

    :param record: The decoded file, of format :data:`RUN_FORMAT`.
    :param spec: The run it should hold.
    :return: Whether it is complete.
    """
    if not _finite_number(record.get("final_return")):
        return False
    if isinstance(spec, RunSpec):
        curve = record.get("curve")
        if not (isinstance(curve, list) and len(curve) > 0):
            return False
        method = METHODS[spec.cell.method]
        if method.needs_demos and method.family in IMITATING_FAMILIES:
            return _finite_number(record.get("agreement_after_imitation"))
    return True


def grid_status(specs: Sequence[RunSpec], results_dir: str) -> GridStatus:
    """
    Sort runs into done / to do / stale by their files in ``results_dir``.

    :param specs: The grid's runs.
    :param results_dir: Results folder.
    :return: The status. A file that cannot be read, or that lacks the fields of a finished run (only ``format`` and
        ``spec``, an empty or missing ``curve``, no ``final_return``), counts as not done: it holds no result, so it
        goes to ``todo`` and is rewritten, whatever its spec. A complete file with another spec, or a file of another
        format, is stale.
    """
    status = GridStatus([], [], [])
    for spec in specs:
        path = run_path(results_dir, spec)
        try:
            with open(path) as file:
                stored = json.load(file)
        except (OSError, ValueError):
            status.todo.append(spec)
            continue
        if not isinstance(stored, dict):  # valid JSON, but not a record (e.g. ``null``): unreadable as a run
            status.todo.append(spec)
        elif stored.get("format") != RUN_FORMAT:
            status.stale.append(spec)
        elif not _is_complete(stored, spec):
            status.todo.append(spec)
        elif stored.get("spec") == json.loads(json.dumps(spec.to_dict())):
            status.done.append(spec)
        else:
            status.stale.append(spec)
    return status


_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
_ORPHANED_EXIT_CODE = 1
_PARENT_POLL_SECONDS = 1.0
_TERMINATE_GRACE_SECONDS = 5.0


def _set_parent_death_signal() -> bool:
    """
    Ask Linux to send this process ``SIGKILL`` when its parent dies (``prctl(PR_SET_PDEATHSIG)``).

    The signal follows the death of the parent *thread* that started this process: the pool starts its processes
    from the thread of :func:`run_grid`, which outlives them.

    :return: Whether it is armed (``False`` off Linux or where libc's ``prctl`` cannot be called).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)  # the symbols the interpreter is linked with, libc's among them
        prctl = libc.prctl
    except (OSError, AttributeError):
        return False
    arguments = (ctypes.c_ulong(signal.SIGKILL), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    return int(prctl(ctypes.c_int(_PR_SET_PDEATHSIG), *arguments)) == 0


def _watch_parent(parent_pid: int, poll_seconds: float = _PARENT_POLL_SECONDS) -> threading.Thread:
    """
    Start a daemon thread that ends this process as soon as its parent is no longer ``parent_pid``.

    An orphan is adopted by another process (init or a subreaper), so its ``os.getppid()`` changes; this is how a
    POSIX system without ``PR_SET_PDEATHSIG`` sees the driver die. ``os._exit``: ``sys.exit`` would end the thread only.

    :param parent_pid: The process id of the parent this process must die with.
    :param poll_seconds: Seconds between checks.
    :return: The thread.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        os._exit(_ORPHANED_EXIT_CODE)

    thread = threading.Thread(target=watch, name="watch-parent", daemon=True)
    thread.start()
    return thread


def _die_with_parent(parent_pid: int) -> None:
    """
    Make this process end when ``parent_pid``, its parent, dies: by ``PR_SET_PDEATHSIG`` on Linux, else by a
    watchdog thread; if the parent is already gone, end now.

    :param parent_pid: The process id of the parent (taken by the parent: here it may be gone already).
    """
    if not _set_parent_death_signal():
        _watch_parent(parent_pid)
    # the parent may have died before the signal was armed: nothing would send it any more
    if os.getppid() != parent_pid:
        os._exit(_ORPHANED_EXIT_CODE)


def _run_in_child(
    sender: Connection, execute: Callable[..., Dict[str, Any]], spec: RunSpec, data_dir: Optional[str], parent_pid: int
) -> None:
    """The body of a run's process: run it and send back ``(True, record)`` or ``(False, exception)``."""
    # a run whose driver is gone has nobody to send its result to, and would compete with the resumed grid for CPU
    _die_with_parent(parent_pid)
    try:
        outcome: Tuple[bool, Any] = (True, execute(spec, data_dir))
    except BaseException as err:  # KeyboardInterrupt included: the driver reports it as the run's failure
        outcome = (False, err)
    try:
        sender.send(outcome)
    except Exception as err:  # an exception or a record that does not pickle
        sender.send((False, RuntimeError(f"the run's outcome could not be sent back: {err!r} ({outcome[1]!r})")))
    finally:
        sender.close()


def _exit_code(process: BaseProcess, wait_seconds: float = 5.0) -> Optional[int]:
    """
    ``process.exitcode`` once it has ended. When :meth:`_LocalPool.shutdown` reaps the process in another thread at the
    same time, ``join()`` here returns before that thread has recorded the code (multiprocessing's ``waitpid`` gets
    ``ECHILD`` in the second thread), so wait for it, at most ``wait_seconds``.
    """
    process.join()
    deadline = time.monotonic() + wait_seconds
    while process.exitcode is None and time.monotonic() < deadline:
        time.sleep(0.01)
    return process.exitcode


class _LocalPool:
    """
    One fresh spawned process per run (no state leaks between runs); ``run_grid`` keeps at most ``workers`` in flight.

    Not ``ProcessPoolExecutor(max_tasks_per_child=1)``: on Python 3.11 its replacement workers can hang interpreter
    exit after a shutdown (CPython issues 115634 and 152967). Here each run's process is started, collected and, on
    shutdown, terminated by this class, so nothing is left behind; and each dies with the process that started it,
    even one killed by ``SIGKILL`` (see :func:`_die_with_parent`).
    """

    def __init__(self) -> None:
        self.context = multiprocessing.get_context("spawn")
        self.processes: List[BaseProcess] = []

    def submit(self, execute: Callable[..., Dict[str, Any]], spec: RunSpec, data_dir: Optional[str]) -> Future:
        future: Future = Future()
        future.set_running_or_notify_cancel()
        receiver, sender = self.context.Pipe(duplex=False)
        process = self.context.Process(
            target=_run_in_child, args=(sender, execute, spec, data_dir, os.getpid()), name=spec.run_id
        )
        process.start()
        sender.close()  # the child holds the only sending end: its death ends the receiver with EOFError
        self.processes.append(process)
        threading.Thread(target=self._collect, args=(process, receiver, future), daemon=True).start()
        return future

    @staticmethod
    def _collect(process: BaseProcess, receiver: Connection, future: Future) -> None:
        try:
            succeeded, payload = receiver.recv()
        except EOFError:
            future.set_exception(
                RuntimeError(f"the run's process ended (exit code {_exit_code(process)}) without sending a result")
            )
            return
        finally:
            receiver.close()
        process.join()
        if succeeded:
            future.set_result(payload)
        else:
            future.set_exception(payload)

    def shutdown(self) -> None:
        # after a normal end every process has exited; after an interruption the runs still going are stopped, and a
        # run that ignores SIGTERM is killed after a grace period rather than hold the driver forever
        for process in self.processes:
            if process.is_alive():
                process.terminate()
        deadline = time.monotonic() + _TERMINATE_GRACE_SECONDS
        for process in self.processes:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join()
        self.processes = []


class _RayPool:
    """Runs as Ray tasks of one CPU each; records come back to the driver, which writes the files."""

    def __init__(self, address: str, num_cpus: Optional[int]) -> None:
        try:
            import ray
        except ImportError as err:
            raise ImportError("--ray-address needs Ray: pip install sb3-forger[ray]") from err
        self.ray = ray
        # the harness is not installed: Ray's workers import it from the benchmarks folder, as the scripts do
        runtime_env = {"env_vars": {"PYTHONPATH": os.pathsep.join(filter(None, [HARNESS_ROOT, os.environ.get("PYTHONPATH")]))}}
        if address == "local":
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
        else:
            ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
        self.tasks: Dict[Any, Any] = {}

    def submit(self, execute: Callable[..., Dict[str, Any]], spec: RunSpec, data_dir: Optional[str]) -> Future:
        if execute not in self.tasks:
            self.tasks[execute] = self.ray.remote(num_cpus=1, max_calls=1)(execute)
        return self.tasks[execute].remote(spec, data_dir).future()

    def shutdown(self) -> None:
        self.ray.shutdown()


class GridTerminated(SystemExit):
    """
    Raised by :func:`run_grid` when a ``SIGTERM`` stopped the grid: its runs in flight were terminated and left
    without files, every file written before is kept, and nothing partial was written. Uncaught, it ends the
    interpreter with exit status ``128 + signal`` (143), as a process killed by the signal would report; the message
    has been printed to stderr.

    :param message: What was stopped and what was kept.
    :param signum: The signal received.
    """

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(128 + signum)
        self.message = message
        self.signum = signum

    def __str__(self) -> str:
        return self.message


class _Terminated(BaseException):
    """A termination signal arrived (``BaseException``: no ``except Exception`` of a run's outcome swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _TerminationHandler:
    """
    ``SIGTERM`` handling of :func:`run_grid`: the signal interrupts the driver at once only while it waits for runs;
    elsewhere (a file being written, a run being started) it is noted and acted on at the next :meth:`check`, so that
    a step is never cut half-way (a started process the pool does not know of yet, an unfinished write).
    """

    def __init__(self) -> None:
        self.received: Optional[int] = None
        self.waiting = False
        self.previous: Any = None
        self.installed = False

    def install(self) -> None:
        # Python only lets the main thread set signal handlers; a grid driven from another thread keeps the default
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGTERM, self._handle)
            self.installed = True

    def restore(self) -> None:
        if self.installed:
            signal.signal(signal.SIGTERM, self.previous if self.previous is not None else signal.SIG_DFL)
            self.installed = False

    def _handle(self, signum: int, _frame: Optional[FrameType]) -> None:
        self.received = signum
        if self.waiting:
            raise _Terminated(signum)

    def check(self) -> None:
        """Raise :class:`_Terminated` if a signal arrived."""
        if self.received is not None:
            raise _Terminated(self.received)

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """Let a signal interrupt the body (a wait) at once."""
        self.waiting = True
        try:
            self.check()  # one that arrived before: the wait would not see it
            yield
        finally:
            self.waiting = False


def print_status(specs: Sequence[RunSpec], results_dir: str) -> int:
    """
    Print what :func:`grid_status` finds (the scripts' ``--dry-run``): the counts, then every run still to do or stale.

    :param specs: The grid's runs.
    :param results_dir: Results folder.
    :return: 0, the exit status of a dry run.
    """
    status = grid_status(specs, results_dir)
    print(f"{len(specs)} runs in {results_dir}: {len(status.done)} done, {len(status.todo)} to run, {len(status.stale)} stale")
    for spec in status.todo + status.stale:
        print("  to run:", spec.run_id)
    return 0


def print_outcome(written: Sequence[Any], failed: Sequence[Tuple[str, str]], results: Any) -> int:
    """
    Print what a :func:`run_grid` call did and return the matching exit status.

    :param written: The runs written.
    :param failed: ``(run id, error)`` of every run that failed.
    :param results: The results folder.
    :return: 1 if any run failed, else 0.
    """
    print(f"{len(written)} runs written to {results}; {len(failed)} failed")
    for run_id, error in failed:
        print(f"  {run_id}: {error}")
    return 1 if failed else 0


def run_grid(
    specs: Sequence[RunSpec],
    results_dir: str,
    workers: int = 2,
    data_dir: Optional[str] = None,
    ray_address: Optional[str] = None,
    ray_num_cpus: Optional[int] = None,
    rerun_stale: bool = False,
    progress_bar: bool = True,
    log: Callable[[str], None] = print,
    execute: Callable[..., Dict[str, Any]] = execute_run,
) -> Tuple[List[str], List[Tuple[str, str]]]:
    """
    Run every run of ``specs`` that has no up-to-date file in ``results_dir``.

    :param specs: The runs (see :func:`harness.grids.grid_runs`).
    :param results_dir: Results folder (``runs/`` inside it holds one file per run).
    :param workers: Parallel runs of the local process pool.
    :param data_dir: Folder of the demonstration datasets (default :func:`sb3_forger.datasets.data_dir`).
    :param ray_address: Run on Ray instead: ``"local"`` starts a local instance (``ray_num_cpus`` CPUs), ``"auto"``
        or ``"host:port"`` joins a cluster.
    :param ray_num_cpus: CPUs of a local Ray instance.
    :param rerun_stale: Rerun runs whose file holds another spec instead of stopping.
    :param progress_bar: Whether to show a progress bar.
    :param log: Where progress lines go.
    :param execute: What runs one run (a module-level function, so worker processes can import it).
    :return: Paths of the files written, and ``(run_id, error)`` of the runs that failed.
    :raises ValueError: If a file is stale and ``rerun_stale`` is not set, or ``workers < 1``.
    :raises GridTerminated: If a ``SIGTERM`` arrived (handled when called from the main thread): the runs in flight
        are terminated, the files written are kept, and a message saying so goes to stderr.
    """
    if workers < 1:
        raise ValueError(f"workers={workers}: give at least 1")
    status = grid_status(specs, results_dir)
    if status.stale and not rerun_stale:
        listed = "\n  ".join(run_path(results_dir, spec) for spec in status.stale[:10])
        raise ValueError(
            f"{len(status.stale)} run files in {results_dir} hold another spec than this grid (it changed since they "
            f"ran), e.g.\n  {listed}\nuse another --results folder, or pass --rerun-stale to replace them"
        )
    todo = status.todo + status.stale
    log(
        f"{len(specs)} runs: {len(status.done)} done, {len(todo)} to run"
        + (f" ({len(status.stale)} stale)" if status.stale else "")
    )
    if not todo:
        return [], []
    # each run records its demonstrations on first use (atomically: when two runs record the same dataset at once,
    # the first to finish wins), so the grid starts at once and works the same on every Ray node
    termination = _TerminationHandler()
    termination.install()
    pool: Any = None
    bar = None
    written: List[str] = []
    failed: List[Tuple[str, str]] = []
    queue = list(todo)
    running: Dict[Future, Tuple[RunSpec, float]] = {}
    stopped_by: Optional[int] = None
    try:
        if ray_address is None:
            pool = _LocalPool()
            in_flight_limit = workers
        else:
            pool = _RayPool(ray_address, ray_num_cpus)
            in_flight_limit = max(workers, int(pool.ray.cluster_resources().get("CPU", workers)))
        if progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(specs), initial=len(status.done), unit="run", desc="grid")
        while queue or running:
            termination.check()
            while queue and len(running) < in_flight_limit:
                spec = queue.pop(0)
                running[pool.submit(execute, spec, data_dir)] = (spec, time.time())
            with termination.interruptible():
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in finished:
                spec, started = running.pop(future)
                try:
                    record = future.result()
                except Exception as err:  # one failed run must not stop the grid
                    message = "".join(traceback.format_exception_only(type(err), err)).strip()
                    failed.append((spec.run_id, message))
                    log(f"FAILED {spec.run_id}: {message}")
                else:
                    path = run_path(results_dir, spec)
                    _write_record(path, record)
                    written.append(path)
                    done = len(status.done) + len(written)
                    log(
                        f"[{done}/{len(specs)}] {spec.run_id}: final return {record['final_return']:.1f} "
                        f"({time.time() - started:.0f} s)"
                    )
                if bar is not None:
                    bar.update(1)
    except _Terminated as stop:
        stopped_by = stop.signum
    finally:
        if bar is not None:
            bar.close()
        # the pool does not touch the futures, whose locks a signal may have interrupted mid-wait
        if pool is not None:
            pool.shutdown()
        termination.restore()
    if stopped_by is not None:
        stopped = [spec.run_id for spec, _ in running.values()]
        name = signal.Signals(stopped_by).name
        message = (
            f"run_grid stopped by {name}: {len(stopped)} runs in flight were terminated and left without files"
            + (f" ({', '.join(stopped)})" if stopped else "")
            + f"; the {len(status.done) + len(written)} run files written in {results_dir} are kept "
            f"({len(written)} of them in this call); run the same command again to resume"
        )
        print(message, file=sys.stderr, flush=True)
        raise GridTerminated(message, stopped_by)
    return written, failed
