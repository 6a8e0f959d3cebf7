"""Offline simulation speed: one offline run (bench.sim.offline) vs a vectorised batch (bench.sim.batch).

Run: ``python benchmarks/bench_sim.py [--profile sine] [--duration 5] [--runs 1000] [--chunk 500]``
(prints a table; not a test). The single run is measured twice: ``simulate`` as shipped (it always
records to MCAP; here to a temporary file) and the same node sequence on the in-process bus with no
writer (frames still encoded/decoded, nothing recorded), to show what recording costs. The batch is
``run_batch`` over ``--runs`` parameter sets (eps_inv spread over 500..1500, one encoder seed per run,
encoder noise on), metrics and pass/fail included.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

import numpy as np

from bench.driver.core import DriverConfig, DriverCore
from bench.profiles import load_profile
from bench.protocol import Codec
from bench.session import BenchFrames
from bench.sim.batch import run_batch
from bench.sim.offline import InProcessBus, _BenchListener, run_sequence, simulate
from plant_emulator.core import PlantConfig, PlantCore


class _NoWriter:
    """Stands in for the RunWriter: events are dropped, the bus is given no writer (no frames recorded)."""

    def event(self, *_a, **_k) -> None:
        pass


def single_unrecorded(profile) -> float:
    codec = Codec.load()
    plant = PlantCore(codec, PlantConfig.from_profile(profile))
    driver = DriverCore(codec, DriverConfig(control_rate_hz=profile.controller.rate_hz))
    bench = _BenchListener(codec)
    bus = InProcessBus({"bench": bench, "driver": driver, "plant": plant}, None)
    t = time.perf_counter()
    run_sequence(bus, bench, driver, plant, BenchFrames(codec, profile), profile, _NoWriter())
    return time.perf_counter() - t


def single_recorded(profile) -> float:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        simulate(profile, os.path.join(d, "run.mcap"))
        return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="sine")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--chunk", type=int, default=500)
    a = ap.parse_args(argv)
    base = load_profile(a.profile, [f"duration_s={a.duration}", "rig.encoders.motor_noise_counts=1.0",
                                    "rig.encoders.joint_noise_counts=1.0"])
    rate = base.controller.rate_hz
    n_ticks = base.n_ticks
    print(f"profile {a.profile} ({base.rig.kind}), {a.duration:g} s at {rate:g} Hz = {n_ticks} ticks, "
          f"substeps {base.rig.substeps}; numpy {np.__version__}, python {sys.version.split()[0]}")

    w_rec = single_recorded(base)
    w_norec = single_unrecorded(base)
    sets = [{"controller.eps_inv": float(e), "rig.encoders.seed": i}
            for i, e in enumerate(np.linspace(500.0, 1500.0, a.runs))]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    res = run_batch(base, sets, chunk_size=a.chunk)
    w_batch = time.perf_counter() - t
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    per_run = w_batch / a.runs

    rows = [
        ("single offline run, simulate() (records MCAP)", w_rec, a.duration / w_rec, w_rec),
        ("single offline run, same bus sequence, no recording", w_norec, a.duration / w_norec, w_norec),
        (f"batch of {a.runs} (chunk {a.chunk}), total", w_batch, a.runs * a.duration / w_batch, per_run),
    ]
    print()
    print(f"{'case':56s} {'wall s':>9s} {'sim-s/wall-s':>13s} {'wall s/run':>11s}")
    for name, w, speed, pr in rows:
        print(f"{name:56s} {w:9.3f} {speed:13.2f} {pr:11.4f}")
    print()
    print(f"per-run cost, batch vs simulate():        {w_rec / per_run:8.1f}x cheaper (target >= 50x)")
    print(f"per-run cost, batch vs unrecorded single: {w_norec / per_run:8.1f}x cheaper")
    print(f"batch: {res.passed.sum()} of {a.runs} runs pass the profile limits, {res.diverged.sum()} diverged; "
          f"peak RSS grew by {(rss1 - rss0) / 1024:.0f} MB (ru_maxrss)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
