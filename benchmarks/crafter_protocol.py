"""
Crafter's own evaluation protocol for the Crafter benchmark (see ``benchmarks/harness/crafter/protocol.py``): every
method trains for 1M env steps on ``sb3_forger/CrafterSymbolic-v0`` and is scored on all its training episodes
(success rates of the 22 achievements, Crafter score), then on the benchmark's evaluation pool. Resumes where it stopped.

    python benchmarks/crafter_protocol.py --workers 2                 # every run: 5 methods x seeds 0 1 2
    python benchmarks/crafter_protocol.py --methods hier-survival hier --seeds 0
    python benchmarks/crafter_protocol.py --smoke                     # tiny budget, a few minutes
    python benchmarks/crafter_protocol.py --dry-run                   # what is done, what is left
    python benchmarks/crafter_protocol.py --set budget=200000 --results benchmarks/results/crafter-protocol-200k

Every finished run is written to ``<results>/runs/protocol/<method>/seed<k>.json`` (default results folder
``benchmarks/results/crafter-protocol``, or ``benchmarks/results/crafter-protocol-smoke`` with ``--smoke``); running
the same command again skips those. While a run trains, it rewrites ``seed<k>.partial.json`` beside that file every
``stats_interval`` env steps (default 50000) with its training episodes so far, so a run stopped early leaves the
statistics of its first steps. The demonstrations are recorded on first use into ``--data-dir`` (default
``$SB3_FORGER_DATA``, else ``benchmarks/demos``). ``python benchmarks/report.py`` puts the tables into REPORT.md.
"""

import argparse
import os
import sys
from typing import Optional, Sequence

from harness.crafter import (
    PROTOCOL_METHODS,
    PROTOCOL_SEEDS,
    PROTOCOL_SMOKE_SETTINGS,
    PROTOCOL_STANDARD_SETTINGS,
    protocol_executor,
    protocol_runs,
)
from harness.runner import grid_status, print_outcome, run_grid

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--smoke", action="store_true", help="tiny budget and pool (grid crafter-protocol-smoke)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(PROTOCOL_SEEDS), help="seeds (default 0 1 2)")
    parser.add_argument("--methods", nargs="+", choices=list(PROTOCOL_METHODS), help="only these methods")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (each one process, one thread)")
    parser.add_argument("--results", help="results folder (default benchmarks/results/crafter-protocol[-smoke])")
    parser.add_argument("--data-dir", help="demonstrations folder")
    parser.add_argument("--rerun-stale", action="store_true", help="rerun runs whose file holds another spec")
    parser.add_argument("--dry-run", action="store_true", help="print what is done and what is left, run nothing")
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="change ProtocolSettings fields, e.g. --set budget=200000 stats_interval=20000 (needs --results)",
    )
    args = parser.parse_args(argv)
    if args.set and not args.results:
        parser.error("--set changes the settings of every run: give them a --results folder of their own")
    try:
        settings = (PROTOCOL_SMOKE_SETTINGS if args.smoke else PROTOCOL_STANDARD_SETTINGS).with_assignments(args.set)
        specs = protocol_runs(seeds=args.seeds, methods=args.methods, smoke=args.smoke, settings=settings)
    except ValueError as error:
        parser.error(str(error))
    default_results = "crafter-protocol-smoke" if args.smoke else "crafter-protocol"
    results = args.results or os.path.join(BENCHMARKS_DIR, "results", default_results)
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
        execute=protocol_executor(results),
    )
    return print_outcome(written, failed, results)


if __name__ == "__main__":
    sys.exit(main())
