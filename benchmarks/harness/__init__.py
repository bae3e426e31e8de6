"""
The benchmark harness: grids of (experiment, environment, demonstrations, method, seed) runs, a resumable runner over a
process pool or a Ray cluster, and the aggregation of run files into tables, plots and a report. It is not part of the
installed package: the scripts in ``benchmarks/`` import it from their own folder.

- :mod:`harness.grids`: what is run (the paper's comparisons, and a smoke grid);
- :mod:`harness.methods`: how each method is built, trained and evaluated;
- :mod:`harness.runner`: running a grid, one JSON file per finished run;
- :mod:`harness.aggregate` and :mod:`harness.plots`: the results;
- :mod:`harness.crafter`: the Crafter evaluation of the hierarchy.
"""
