"""The parts of ``benchmarks/bench_realtime.py``: the host's floor and the reference loops
(:mod:`.reference`), long runs and memory (:mod:`.endurance`), per-tick costs (:mod:`.costs`)."""
