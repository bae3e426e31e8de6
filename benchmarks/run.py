"""
Run a benchmark grid (see ``benchmarks/harness/grids.py``), resuming where it stopped.

    python benchmarks/run.py --grid paper --n-seeds 5 --workers 2        # the paper's comparisons, seeds 0..4
    python benchmarks/run.py --smoke                                      # a few tiny runs, minutes
    python benchmarks/run.py --grid paper --experiments tiers --methods forger dqfd --seeds 0 1
    python benchmarks/run.py --grid paper --ray-address auto              # on a running Ray cluster
    python benchmarks/run.py --grid paper --dry-run                       # what is done, what is left

Every finished run is written to ``<results>/runs/<experiment>/<env>/<demos>/<method>/seed<k>.json``; running the
same command again skips those. ``python benchmarks/report.py`` turns the files into tables, plots and REPORT.md.
Demonstrations are recorded on first use into ``--data-dir`` (default ``$SB3_FORGER_DATA``, else
``benchmarks/demos``).
"""

import argparse
import os
import sys
from typing import Optional, Sequence

from harness.grids import GRIDS, grid_runs
from harness.runner import default_data_dir, print_outcome, print_status, run_grid

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid", choices=sorted(GRIDS), default="paper")
    parser.add_argument("--smoke", action="store_true", help="the smoke grid, seeds 0 and 1 unless --seeds is given")
    parser.add_argument("--n-seeds", type=int, help="run seeds 0..N-1 (default 5, smoke grid 2)")
    parser.add_argument("--seeds", type=int, nargs="+", help="run exactly these seeds instead")
    parser.add_argument("--experiments", nargs="+", help="only these experiments")
    parser.add_argument("--methods", nargs="+", help="only these methods")
    parser.add_argument("--envs", nargs="+", help="only these environments")
    parser.add_argument("--demos", nargs="+", help="only these demonstration datasets ('none': methods without demos)")
    parser.add_argument("--workers", type=int, default=2, help="parallel runs of the local process pool")
    parser.add_argument("--results", help="results folder (default benchmarks/results/<grid>)")
    parser.add_argument("--data-dir", help="demonstration datasets folder")
    parser.add_argument("--ray-address", help="run on Ray: 'local' (a local instance), 'auto' or host:port")
    parser.add_argument("--ray-num-cpus", type=int, help="CPUs of a local Ray instance")
    parser.add_argument("--rerun-stale", action="store_true", help="rerun runs whose file holds another spec")
    parser.add_argument("--dry-run", action="store_true", help="print what is done and what is left, run nothing")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    args = parser.parse_args(argv)

    grid = "smoke" if args.smoke else args.grid
    if args.seeds is not None:
        seeds = args.seeds
    else:
        n_seeds = args.n_seeds if args.n_seeds is not None else (2 if args.smoke else 5)
        if n_seeds < 1:
            parser.error(f"--n-seeds {n_seeds}: give at least 1")
        seeds = list(range(n_seeds))
    specs = grid_runs(grid, seeds, experiments=args.experiments, methods=args.methods, envs=args.envs, demos=args.demos)
    results = args.results or os.path.join(BENCHMARKS_DIR, "results", grid)
    data_dir = default_data_dir(args.data_dir)
    if args.dry_run:
        return print_status(specs, results)
    written, failed = run_grid(
        specs,
        results,
        workers=args.workers,
        data_dir=data_dir,
        ray_address=args.ray_address,
        ray_num_cpus=args.ray_num_cpus,
        rerun_stale=args.rerun_stale,
        progress_bar=not args.no_progress,
        log=lambda line: print(line, flush=True),
    )
    return print_outcome(written, failed, results)


if __name__ == "__main__":
    sys.exit(main())
