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
from harness.crafter.command_line import add_grid_arguments, results_folder, run_or_list, settings_from_arguments

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of the main experiment (default 0 1)")
    parser.add_argument("--ablation-seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of the ablation")
    parser.add_argument("--experiments", nargs="+", choices=sorted(CRAFTER_EXPERIMENTS), help="only these experiments")
    parser.add_argument("--methods", nargs="+", choices=list(CRAFTER_METHODS), help="only these methods")
    add_grid_arguments(parser, "crafter", "CrafterSettings", "budget=200000 buffer_size=100000")
    args = parser.parse_args(argv)
    settings = settings_from_arguments(parser, args, SMOKE_SETTINGS, STANDARD_SETTINGS)
    specs = crafter_runs(
        seeds=args.seeds,
        ablation_seeds=args.ablation_seeds,
        experiments=args.experiments,
        methods=args.methods,
        smoke=args.smoke,
        settings=settings,
    )
    results = results_folder(args, BENCHMARKS_DIR, "crafter")
    return run_or_list(specs, args, results, execute_crafter_run)


if __name__ == "__main__":
    sys.exit(main())
