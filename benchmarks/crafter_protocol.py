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
from harness.crafter.command_line import add_grid_arguments, results_folder, run_or_list, settings_from_arguments

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(PROTOCOL_SEEDS), help="seeds (default 0 1 2)")
    parser.add_argument("--methods", nargs="+", choices=list(PROTOCOL_METHODS), help="only these methods")
    add_grid_arguments(parser, "crafter-protocol", "ProtocolSettings", "budget=200000 stats_interval=20000")
    args = parser.parse_args(argv)
    settings = settings_from_arguments(parser, args, PROTOCOL_SMOKE_SETTINGS, PROTOCOL_STANDARD_SETTINGS)
    try:
        specs = protocol_runs(seeds=args.seeds, methods=args.methods, smoke=args.smoke, settings=settings)
    except ValueError as error:
        parser.error(str(error))
    results = results_folder(args, BENCHMARKS_DIR, "crafter-protocol")
    return run_or_list(specs, args, results, protocol_executor(results))


if __name__ == "__main__":
    sys.exit(main())
