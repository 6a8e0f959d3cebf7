"""Deliberately broken bench variants (mutants) and the matrix that checks every profile rejects them.

:mod:`bench.mutants.catalog` defines the mutants and the two hooks they act through (overrides of what
the bench configures, a setpoint-stream transform); :mod:`bench.mutants.matrix` runs them offline in
vectorised batches and judges each run by the shipped profile's own limits (``bench mutants``).
"""
