"""Controller comparison and robustness (Monte Carlo) studies on the vectorised batch (issue 10).

- :mod:`bench.study.dists`, :mod:`bench.study.design`: ``--vary KEY=DIST`` and each sample's overrides;
- :mod:`bench.study.sweep`: chunks of samples evaluated with :func:`bench.sim.batch.run_batch`,
  reduced as they arrive into pass rates and p5 / p50 / p95 / worst per metric and controller;
- :mod:`bench.study.dask_exec`: the same chunks on a Dask cluster (``--dask``);
- :mod:`bench.study.compare`: every profile with every controller (``bench compare``);
- :mod:`bench.study.doc`: the generated results page ``docs/comparison.md``.
"""
