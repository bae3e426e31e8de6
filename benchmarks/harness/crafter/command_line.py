"""What the two Crafter scripts (``crafter_hierarchy.py``, ``crafter_protocol.py``) share on their command line."""

import argparse
import os
from typing import Any, Callable, Dict, Sequence

from harness.runner import default_data_dir, print_outcome, print_status, run_grid

__all__ = ["add_grid_arguments", "results_folder", "run_or_list", "settings_from_arguments"]


def add_grid_arguments(parser: argparse.ArgumentParser, default_results: str, settings_class: str, example: str) -> None:
    """
    Add the options every Crafter grid script takes: ``--smoke``, ``--workers``, ``--results``, ``--data-dir``,
    ``--rerun-stale``, ``--dry-run`` and ``--set``.

    :param parser: The script's parser (its own options added before or after).
    :param default_results: The default results folder's name under ``benchmarks/results`` (``-smoke`` appended for
        ``--smoke``).
    :param settings_class: The settings class whose fields ``--set`` changes, for the help text.
    :param example: An example of ``--set`` assignments, for the help text.
    """
    parser.add_argument("--smoke", action="store_true", help=f"tiny budget and pool (grid {default_results}-smoke)")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (each one process, one thread)")
    parser.add_argument("--results", help=f"results folder (default benchmarks/results/{default_results}[-smoke])")
    parser.add_argument("--data-dir", help="demonstrations folder")
    parser.add_argument("--rerun-stale", action="store_true", help="rerun runs whose file holds another spec")
    parser.add_argument("--dry-run", action="store_true", help="print what is done and what is left, run nothing")
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help=f"change {settings_class} fields, e.g. --set {example} (needs --results)",
    )


def settings_from_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace, smoke: Any, standard: Any) -> Any:
    """
    The settings the command line asks for: the smoke or standard settings with the ``--set`` assignments. Exits
    with the parser's error when ``--set`` comes without ``--results`` (the runs would land among the standard ones)
    or an assignment is refused.

    :param parser: The script's parser.
    :param args: Its parsed arguments.
    :param smoke: The smoke settings (``--smoke``).
    :param standard: The standard settings.
    :return: The settings.
    """
    if args.set and not args.results:
        parser.error("--set changes the settings of every run: give them a --results folder of their own")
    try:
        return (smoke if args.smoke else standard).with_assignments(args.set)
    except ValueError as error:
        parser.error(str(error))


def results_folder(args: argparse.Namespace, benchmarks_dir: str, default_results: str) -> str:
    """
    The results folder: ``--results``, else ``benchmarks/results/<default_results>`` (``-smoke`` appended for
    ``--smoke``).

    :param args: The parsed arguments.
    :param benchmarks_dir: The ``benchmarks`` folder.
    :param default_results: The default results folder's name under ``benchmarks/results``.
    :return: The folder.
    """
    return args.results or os.path.join(
        benchmarks_dir, "results", f"{default_results}-smoke" if args.smoke else default_results
    )


def run_or_list(
    specs: Sequence[Any],
    args: argparse.Namespace,
    results: str,
    execute: Callable[..., Dict[str, Any]],
) -> int:
    """
    Run the grid's missing runs (finished ones are skipped), or with ``--dry-run`` print what is done and what is left.

    :param specs: The grid's runs.
    :param args: The parsed arguments (:func:`add_grid_arguments`'s options).
    :param results: The results folder (:func:`results_folder`).
    :param execute: What runs one spec in a worker process.
    :return: The script's exit status.
    """
    data_dir = default_data_dir(args.data_dir)
    if args.dry_run:
        return print_status(specs, results)
    written, failed = run_grid(
        specs,
        results,
        workers=args.workers,
        data_dir=data_dir,
        rerun_stale=args.rerun_stale,
        progress_bar=False,
        log=lambda line: print(line, flush=True),
        execute=execute,
    )
    return print_outcome(written, failed, results)
