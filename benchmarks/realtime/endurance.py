"""Long runs: RSS over a soak, deadline misses per minute, stalls; max RSS of short vs long runs."""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from pathlib import Path

from bench.profiles import load_profile
from bench.recording.reader import stream_recording
from bench.report.judge import MISSES_EVENT, STALL_EVENT, TIMING_EVENT
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import resolve_bus_config
from realtime.common import run_profile, stamp

PER_MINUTE = 300000  # ticks in a minute at 5 kHz


def _rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _soak_child(seconds: float, out: Path, interface, channel, q) -> None:
    """One realtime sine of ``seconds`` in its own process: its RSS every 10 s and at its peak."""
    import resource

    samples: list[tuple[float, float]] = []
    done = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        while not done.wait(10.0):
            samples.append((time.monotonic() - t0, _rss_mb()))

    threading.Thread(target=sample, daemon=True).start()
    o = run_profile("sine", [f"duration_s={seconds}"], out, interface, channel)
    done.set()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    q.put((o.verdict, o.report.invalid_reason if o.report else o.aborted, o.finished_s, time.monotonic() - t0,
           samples, peak_mb))


def _soak_one(seconds: float, out: Path, args):
    q = mp.Queue()
    p = mp.Process(target=_soak_child, args=(seconds, out, args.interface, args.channel, q))
    p.start()
    res = q.get()
    p.join()
    return res


def soak(args, tmp: Path) -> None:
    """A 10-s and an ``--soak`` s realtime sine, each in a fresh process (max RSS is per process)."""
    print(f"# {stamp()}")
    short = _soak_one(10.0, tmp / "short.mcap", args)
    out = tmp / "soak.mcap"
    verdict, why, finished_s, wall_s, samples, peak_mb = _soak_one(args.soak, out, args)
    for t, mb in samples:
        print(f"t {t:7.1f} s  bench RSS {mb:7.1f} MB")
    print(f"10 s run: {short[0]}, bench max RSS {short[5]:.1f} MB, recording finished {short[2] or float('nan'):.2f} s "
          f"after the stream")
    print(f"{args.soak:g} s run: {verdict} ({why}); bench max RSS {peak_mb:.1f} MB (+{peak_mb - short[5]:.1f} MB), "
          f"recording finished {finished_s or float('nan'):.2f} s after the stream; run + recording + judge "
          f"{wall_s:.1f} s")
    rec = stream_recording(out)  # events only: the frames stay in the file
    per_min: dict[int, int] = {}
    stalls: dict[int, int] = {}
    ticks = PER_MINUTE
    for _t, ev in rec.events:
        if ev.get("kind") == MISSES_EVENT:
            first = ev.get("first_measured_tick") or 0
            for a, c in ev.get("ranges") or ():
                if a >= first:  # the run's ticks (before its first setpoint the rig held still)
                    per_min[(a - first) // PER_MINUTE] = per_min.get((a - first) // PER_MINUTE, 0) + c
        elif ev.get("kind") == STALL_EVENT and ev["t_run_s"] >= 0:
            stalls[int(ev["t_run_s"] // 60)] = stalls.get(int(ev["t_run_s"] // 60), 0) + 1
        elif ev.get("kind") == TIMING_EVENT and ev.get("ticks"):
            ticks = int(ev["ticks"])
    for minute in sorted(set(per_min) | set(stalls)):
        n = min(PER_MINUTE, max(1, ticks - minute * PER_MINUTE))  # the last minute may be partial
        print(f"minute {minute}: {per_min.get(minute, 0)} deadline misses of its {n} ticks "
              f"({100 * per_min.get(minute, 0) / n:.2f} %), {stalls.get(minute, 0)} stalls")


def _memory_child(mode: str, seconds: float, out: Path, interface, channel, q) -> None:
    """One ``sine`` of ``seconds`` (offline ``simulate``, or ``run_on_bus`` in ``mode``) in its own
    process: its max RSS, the wall time, and (bus runs) the time from the end of the stream to the
    recording finished and from then to the verdict."""
    import resource

    t0 = time.monotonic()
    if mode == "offline":
        from bench.sim.offline import simulate

        rep = simulate(load_profile("sine", [f"duration_s={seconds}"]), out).report
        verdict, finished_s = rep.verdict, None
    else:
        last = [t0]  # the last progress report of the stream: its end, as near as the bench sees it
        stream_mb = [0.0]  # the largest RSS seen at progress reports while streaming

        sampled = [t0]

        def hook(frac: float, _pids) -> None:
            last[0] = now = time.monotonic()
            if now - sampled[0] >= 1.0:  # at most once a second
                sampled[0] = now
                stream_mb[0] = max(stream_mb[0], _rss_mb())

        prof = load_profile("sine", [f"duration_s={seconds}"])
        o = run_on_bus(prof, RunOptions(bus=resolve_bus_config(interface, channel), output=out, mode=mode,
                                        hook=hook))
        verdict, finished_s = o.verdict, (o.finished_s, time.monotonic() - last[0], stream_mb[0])
    wall_s = time.monotonic() - t0
    q.put((verdict, finished_s, wall_s, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))


def memory(args, tmp: Path) -> None:
    """Max RSS of the bench process for short and long runs of each mode, each in a fresh process."""
    print(f"# {stamp()}; host {os.uname().nodename} {os.cpu_count()} CPUs")
    print("streaming: the largest RSS at the stream's progress reports (at most one a second); finished: from the end of "
          "the stream to the recording closed (realtime: the bench's own figure); verdict: from the stream's "
          "last progress report to the judged, amended recording")
    print(f"{'mode':9s} {'duration':>9s} {'ticks':>8s} {'verdict':8s} {'max RSS':>9s} {'vs first':>9s} "
          f"{'streaming':>9s} {'finished':>9s} {'verdict':>9s} {'wall':>8s}")
    first: dict[str, float] = {}
    for item in args.memory_runs.split(","):
        mode, seconds = item.split(":")
        q = mp.Queue()
        out = tmp / f"mem-{mode}-{seconds}.mcap"
        p = mp.Process(target=_memory_child, args=(mode, float(seconds), out, args.interface, args.channel, q))
        p.start()
        verdict, finished_s, wall_s, rss_mb = q.get()
        p.join()
        base = first.setdefault(mode, rss_mb)
        fin_s, verdict_s, stream_mb = finished_s or (None, None, None)
        fin = " ".join(f"{x:8.2f}s" if x is not None else f"{'-':>9s}" for x in (fin_s, verdict_s))
        during = f"{stream_mb:7.1f}MB" if stream_mb else f"{'-':>9s}"
        print(f"{mode:9s} {float(seconds):8.0f}s {int(float(seconds) * 5000):8d} {verdict:8s} {rss_mb:7.1f}MB "
              f"{rss_mb - base:+8.1f}MB {during} {fin} {wall_s:7.1f}s", flush=True)
        out.unlink(missing_ok=True)
