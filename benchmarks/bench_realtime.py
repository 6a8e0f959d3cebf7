"""Timing of bus runs (prints figures; not a test).

Realtime runs of the locked-output profiles on the host-local bus (or any bus given with -i/-c):
achieved control rate, late cycles, latency from encoder frame sent to its command applied (p50, p99,
max), frames rejected, the bus load the traffic would put on classic CAN 1 Mbit/s and CAN FD 1/5 Mbit/s,
and whether the profile's limits passed; then lockstep ticks per second.

    python benchmarks/bench_realtime.py [--profiles step,sine,chirp,square] [--repeat 1] [-i IF -c CH]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from bench.profiles import load_profile
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import resolve_bus_config

COLS = ("achieved_rate_hz", "late_cycle_pct", "latency_p50_us", "latency_p99_us", "latency_max_us",
        "overruns", "slip_s", "rejected_frames", "frames_per_s", "bus_load_classic_1m_pct",
        "bus_load_fd_1m_5m_pct", "bench_cpu_pct")


def host_stalls(seconds: float = 2.0) -> str:
    """How often this host deschedules a busy loop pinned to each CPU (nothing else of ours running)."""
    import multiprocessing as mp

    def probe(cpu: int, q) -> None:
        import gc
        import os
        import time

        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {cpu})
        gc.disable()
        last = t = time.perf_counter()
        end, gaps = t + seconds, []
        while last < end:
            now = time.perf_counter()
            if now - last > 100e-6:
                gaps.append(now - last)
            last = now
        q.put((cpu, len(gaps), sum(g > 1e-3 for g in gaps), max(gaps, default=0.0)))

    q = mp.Queue()
    procs = [mp.Process(target=probe, args=(c, q)) for c in range(os.cpu_count() or 1)]
    for p in procs:
        p.start()
    rows = [q.get() for _ in procs]
    for p in procs:
        p.join()
    return "\n".join(f"cpu {c}: {n} gaps > 100 us, {n1} > 1 ms, longest {mx * 1e3:.2f} ms in {seconds:g} s"
                     for c, n, n1, mx in sorted(rows))


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="step,sine,chirp,square")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--lockstep-profile", default="sine")
    ap.add_argument("-i", "--interface")
    ap.add_argument("-c", "--channel")
    ap.add_argument("--stalls", action="store_true", help="only measure how often the host stalls a pinned busy loop")
    args = ap.parse_args()
    if args.stalls:
        print(host_stalls())
        return
    tmp = Path(tempfile.mkdtemp(prefix="bench-rt-"))
    print("profile   mode      passed  " + "  ".join(COLS))
    for name in args.profiles.split(","):
        for i in range(args.repeat):
            prof = load_profile(name)
            bus = resolve_bus_config(args.interface, args.channel)
            out = run_on_bus(prof, RunOptions(bus=bus, output=tmp / f"{name}-{i}.mcap", mode="realtime"))
            t = out.timing
            passed = "aborted" if out.aborted else (out.report.passed if out.report else "?")
            print(f"{name:9s} realtime  {passed!s:6s}  " + "  ".join(_fmt(t.get(c, "-")) for c in COLS))
            if out.aborted:
                print(f"          ({out.aborted})")
    prof = load_profile(args.lockstep_profile)
    bus = resolve_bus_config(args.interface, args.channel)
    out = run_on_bus(prof, RunOptions(bus=bus, output=tmp / "lockstep.mcap", mode="lockstep"))
    print(f"lockstep {args.lockstep_profile}: {out.timing.get('achieved_rate_hz', float('nan')):.0f} ticks/s "
          f"({prof.n_ticks} ticks), passed={out.report.passed if out.report else '?'}")


if __name__ == "__main__":
    main()
