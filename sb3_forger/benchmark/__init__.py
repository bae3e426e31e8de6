"""
The benchmark suite: grids of (experiment, environment, demonstrations, method, seed) runs, a resumable runner over a
process pool or a Ray cluster, and the aggregation of run files into tables, plots and a report.

- :mod:`sb3_forger.benchmark.grids`: what is run (the paper's comparisons, and a smoke grid);
- :mod:`sb3_forger.benchmark.methods`: how each method is built, trained and evaluated;
- :mod:`sb3_forger.benchmark.runner`: running a grid, one JSON file per finished run;
- :mod:`sb3_forger.benchmark.aggregate` and :mod:`sb3_forger.benchmark.plots`: the results.
"""
