"""
The Crafter evaluation of HierarchicalForgER (see ``benchmarks/harness/crafter/``), resuming where it stopped.

    python benchmarks/crafter_hierarchy.py --workers 2                      # every run of the committed results, two at a time
    python benchmarks/crafter_hierarchy.py --experiments main --methods hier-extract forger
    python benchmarks/crafter_hierarchy.py --seeds 0 1 2 --ablation-seeds 0 1 2 3 4   # more seeds
    python benchmarks/crafter_hierarchy.py --smoke                          # tiny budget, a few minutes
    python benchmarks/crafter_hierarchy.py --dry-run                        # what is done, what is left
    python benchmarks/crafter_hierarchy.py --set budget=200000 --results benchmarks/results/crafter-200k   # other settings

Every finished run is written to ``<results>/runs/<experiment>/<method>/seed<k>.json`` (default results folder
``benchmarks/results/crafter``, or ``benchmarks/results/crafter-smoke`` with ``--smoke``); running the same command
again skips those. The demonstrations are recorded on first use into ``--data-dir`` (default ``$SB3_FORGER_DATA``,
else ``benchmarks/demos``). ``python benchmarks/report.py`` puts the tables and the plot into REPORT.md.
"""

import argparse
import os
import sys
from typing import Optional, Sequence

from harness.crafter import (
    CRAFTER_EXPERIMENTS,
    CRAFTER_METHODS,
    SMOKE_SETTINGS,
    STANDARD_SETTINGS,
    crafter_runs,
    execute_crafter_run,
)
from harness.runner import grid_status, print_outcome, run_grid

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--smoke", action="store_true", help="tiny budget and pool (grid crafter-smoke)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of the main experiment (default 0 1)")
    parser.add_argument("--ablation-seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of the ablation")
    parser.add_argument("--experiments", nargs="+", choices=sorted(CRAFTER_EXPERIMENTS), help="only these experiments")
    parser.add_argument("--methods", nargs="+", choices=list(CRAFTER_METHODS), help="only these methods")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (each one process, one thread)")
    parser.add_argument("--results", help="results folder (default benchmarks/results/crafter[-smoke])")
    parser.add_argument("--data-dir", help="demonstrations folder")
    parser.add_argument("--rerun-stale", action="store_true", help="rerun runs whose file holds another spec")
    parser.add_argument("--dry-run", action="store_true", help="print what is done and what is left, run nothing")
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="change CrafterSettings fields, e.g. --set budget=200000 buffer_size=100000 (needs --results)",
    )
    args = parser.parse_args(argv)
    if args.set and not args.results:
        parser.error("--set changes the settings of every run: give them a --results folder of their own")
    try:
        settings = (SMOKE_SETTINGS if args.smoke else STANDARD_SETTINGS).with_assignments(args.set)
    except ValueError as error:
        parser.error(str(error))

    specs = crafter_runs(
        seeds=args.seeds,
        ablation_seeds=args.ablation_seeds,
        experiments=args.experiments,
        methods=args.methods,
        smoke=args.smoke,
        settings=settings,
    )
    results = args.results or os.path.join(BENCHMARKS_DIR, "results", "crafter-smoke" if args.smoke else "crafter")
    data_dir = args.data_dir or os.environ.get("SB3_FORGER_DATA") or os.path.join(BENCHMARKS_DIR, "demos")
    if args.dry_run:
        status = grid_status(specs, results)  # type: ignore[arg-type]
        print(f"{len(specs)} runs in {results}: {len(status.done)} done, {len(status.todo)} to run, {len(status.stale)} stale")
        for spec in status.todo + status.stale:
            print("  to run:", spec.run_id)
        return 0
    written, failed = run_grid(
        specs,  # type: ignore[arg-type]
        results,
        workers=args.workers,
        data_dir=data_dir,
        rerun_stale=args.rerun_stale,
        progress_bar=False,
        log=lambda line: print(line, flush=True),
        execute=execute_crafter_run,
    )
    return print_outcome(written, failed, results)


if __name__ == "__main__":
    sys.exit(main())
