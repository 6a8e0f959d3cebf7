"""Timing of realtime bus runs (prints figures; not a test).

Default: side by side in one run, on the host-local bus (or -i/-c):
  1. the host's stall floor: how much a pinned busy loop with nothing of ours running is descheduled;
  2. the reference minimal two-process 5 kHz loop (a yardstick, not a product path): a plant that
     sends an 8-byte frame per tick and a driver that answers it, both blocking in ``recv`` with a
     timeout, nothing else (and the same two busy-polling, pinned, as the bench's children are): how
     many ticks miss their deadline (answer not received before the next tick began) and the latency;
  3. ``--runs`` (default 5) realtime ``bench run`` of step and of sine (``--duration`` 3 s each):
     median deadline_miss_pct, latency p50/p99, bench CPU, verdicts; with ``--compare-sequencers``
     interleaved with runs in which the bench sends the setpoints and records (``sequencer="bench"``);
  4. lockstep ticks per second of step and sine, beside the floor: the minimal two-process lockstep
     ping-pong on the same bus (blocking ``recv``), without and with a third node receiving every frame.

    python benchmarks/bench_realtime.py [--runs 5] [--duration 3] [--compare-sequencers] [-i IF -c CH]
    python benchmarks/bench_realtime.py --discrimination [--n 10]   # PASS/FAIL/INVALID per profile
    python benchmarks/bench_realtime.py --soak 600                   # RSS, misses per minute, stalls
    python benchmarks/bench_realtime.py --lockstep                   # lockstep rate beside its floor
    python benchmarks/bench_realtime.py --costs                      # CPU per tick of each process's work
    python benchmarks/bench_realtime.py --memory [--memory-runs offline:10,offline:600,lockstep:10,lockstep:120]
        # max RSS of the bench process, short vs long runs side by side, and how long finishing took
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

from bench.profiles import list_profiles, load_profile
from bench.recording.reader import stream_recording
from bench.report.judge import MISSES_EVENT, STALL_EVENT
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import open_bus, resolve_bus_config

SHIPPED = ("step", "sine", "chirp", "square", "weighted_sine", "hold_push")


def _probe(cpu: int, seconds: float, q) -> None:
    import gc

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    gc.disable()
    last = t = time.perf_counter()
    end, gaps = t + seconds, []
    while last < end:
        now = time.perf_counter()
        if now - last > 20e-6:
            gaps.append(now - last)
        last = now
    q.put((cpu, 100.0 * sum(gaps) / seconds, sum(g > 200e-6 for g in gaps) / seconds, max(gaps, default=0.0)))


def host_floor(seconds: float = 5.0) -> list[tuple[int, float, float, float]]:
    """Per CPU: % of the time a pinned busy loop lost to gaps > 20 us, gaps > 200 us per s, longest (s)."""
    q = mp.Queue()
    procs = [mp.Process(target=_probe, args=(c, seconds, q)) for c in range(os.cpu_count() or 1)]
    for p in procs:
        p.start()
    rows = sorted(q.get() for _ in procs)
    for p in procs:
        p.join()
    return rows


def _pin(cpu: int | None) -> None:
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu % (os.cpu_count() or 1)})


def _ref_driver(cfg, stop, spin: bool = False) -> None:
    _pin((os.cpu_count() or 1) - 1 if spin else None)
    with open_bus(cfg) as bus:
        while not stop.is_set():
            fr = bus.recv(0.0 if spin else 0.01)
            if fr is not None and fr.arbitration_id == 0x100:
                bus.send(0x101, fr.data)


def _ref_plant(cfg, seconds: float, rate_hz: float, q, spin: bool = False) -> None:
    _pin((os.cpu_count() or 1) - 2 if spin else None)
    dt = 1.0 / rate_hz
    with open_bus(cfg) as bus:
        time.sleep(0.5)  # let the driver join the group
        t0 = time.monotonic()
        n_ticks = int(seconds * rate_hz)
        sent: dict[int, float] = {}
        answered_by: dict[int, float] = {}
        lat = []
        for n in range(n_ticks):
            t_tick = t0 + n * dt
            while True:  # wait for the tick, taking answers meanwhile
                left = t_tick - time.monotonic()
                if left <= 0:
                    break
                fr = bus.recv(0.0 if spin else left)
                if fr is not None and fr.arbitration_id == 0x101:
                    seq = int.from_bytes(fr.data[:4], "little")
                    now = time.monotonic()
                    answered_by[seq] = now
                    if seq in sent:
                        lat.append(now - sent[seq])
            sent[n] = time.monotonic()
            bus.send(0x100, n.to_bytes(4, "little") + bytes(4))
        misses = sum(1 for n in range(n_ticks - 1) if answered_by.get(n, 1e18) > t0 + (n + 1) * dt)
        q.put((100.0 * misses / (n_ticks - 1), lat))


def reference_loop(seconds: float = 3.0, rate_hz: float = 5000.0, interface=None, channel=None, spin=False):
    """The minimal two-process loop on the same kind of bus: (deadline miss %, p50 us, p99 us).
    ``spin``: both busy-poll, pinned to the last two CPUs (as the bench's children are by default)."""
    cfg = resolve_bus_config(interface, channel)
    stop = mp.Event()
    q = mp.Queue()
    drv = mp.Process(target=_ref_driver, args=(cfg, stop, spin))
    plant = mp.Process(target=_ref_plant, args=(cfg, seconds, rate_hz, q, spin))
    drv.start()
    plant.start()
    miss, lat = q.get()
    plant.join()
    stop.set()
    drv.join()
    lat = sorted(lat)
    pct = (lambda p: 1e6 * lat[min(len(lat) - 1, int(p * len(lat)))]) if lat else (lambda p: float("nan"))
    return miss, pct(0.5), pct(0.99)


def _ref_listener(cfg, stop, q) -> None:
    """A passive third node that receives every frame (the bench recording a lockstep run)."""
    n = 0
    with open_bus(cfg) as bus:
        q.put("ready")
        while not stop.is_set():
            if bus.recv(0.01) is not None:
                n += 1
    q.put(n)


def _ref_lockstep_plant(cfg, ticks: int, q) -> None:
    with open_bus(cfg) as bus:
        for _ in range(50):  # until the driver answers: it has joined the group
            bus.send(0x100, (2**32 - 1).to_bytes(4, "little") + bytes(4))
            fr = bus.recv(0.02)
            if fr is not None and fr.arbitration_id == 0x101:
                break
        t0 = time.perf_counter()
        for n in range(ticks):
            bus.send(0x100, n.to_bytes(4, "little") + bytes(4))
            while True:  # blocking until the answer to this tick
                fr = bus.recv(1.0)
                if fr is None:
                    q.put(float("nan"))
                    return
                if fr.arbitration_id == 0x101 and int.from_bytes(fr.data[:4], "little") == n:
                    break
        q.put(ticks / (time.perf_counter() - t0))


def reference_lockstep(ticks: int = 20000, interface=None, channel=None, listener: bool = False) -> float:
    """The lockstep floor: ticks per second of the minimal two-process ping-pong on the same kind of bus
    (a plant sends tick n, a driver answers it, the plant waits for the answer, both blocking in ``recv``),
    optionally with a passive third node receiving every frame, as the bench does when it records."""
    cfg = resolve_bus_config(interface, channel)
    stop = mp.Event()
    q, lq = mp.Queue(), mp.Queue()
    procs = [mp.Process(target=_ref_driver, args=(cfg, stop))]
    if listener:
        procs.append(mp.Process(target=_ref_listener, args=(cfg, stop, lq)))
    for pr in procs:
        pr.start()
    if listener:
        lq.get()
    plant = mp.Process(target=_ref_lockstep_plant, args=(cfg, ticks, q))
    plant.start()
    rate = q.get()
    plant.join()
    stop.set()
    for pr in procs:
        pr.join()
    return rate


def lockstep_figures(args, tmp: Path) -> None:
    """The bench's lockstep rate beside the floor that bounds it, measured one after the other."""
    for listener in (False, True):
        rate = reference_lockstep(interface=args.interface, channel=args.channel, listener=listener)
        print(f"reference lockstep ping-pong ({'with' if listener else 'without'} a third node receiving "
              f"every frame): {rate:.0f} ticks/s")
    n = max(1, min(args.runs, 3))
    for name in ("step", "sine"):
        rates: dict[str, list[float]] = {"rig": [], "bench": []}
        verdicts: set[str] = set()
        for i in range(n):  # interleaved: the rig records (default) / the bench streams and records
            for seq, r in rates.items():
                o = _run(name, [], tmp / f"lockstep-{name}-{seq}-{i}.mcap", args.interface, args.channel,
                         mode="lockstep", sequencer=seq)
                r.append(o.timing.get("achieved_rate_hz", float("nan")))
                verdicts.add(str(o.verdict))
        for seq, r in rates.items():
            who = "the rig records (default)" if seq == "rig" else "the bench streams and records"
            print(f"lockstep {name}, {who}: median {statistics.median(r):.0f} ticks/s "
                  f"(range {min(r):.0f}-{max(r):.0f}, x{n}; verdicts {sorted(verdicts)})")


def _run(name: str, overrides, out: Path, interface, channel, mode="realtime", sequencer="rig"):
    prof = load_profile(name, overrides)
    return run_on_bus(prof, RunOptions(bus=resolve_bus_config(interface, channel), output=out, mode=mode,
                                       sequencer=sequencer))


def side_by_side(args, tmp: Path) -> None:
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')} host {os.uname().nodename} {os.cpu_count()} CPUs, "
          f"loadavg {open('/proc/loadavg').read().split()[:3]}")
    for cpu, lost, g200, mx in host_floor():
        print(f"floor cpu{cpu}: pinned busy loop descheduled {lost:.2f} % of the time, "
              f"{g200:.1f} gaps > 200 us per s, longest {mx * 1e3:.2f} ms")
    for spin in (False, True):
        miss, p50, p99 = reference_loop(args.duration, interface=args.interface, channel=args.channel, spin=spin)
        print(f"reference two-process loop ({'busy-polling, pinned' if spin else 'blocking recv'}): "
              f"deadline_miss_pct {miss:.2f}, latency p50 {p50:.0f} us, p99 {p99:.0f} us")
    sequencers = ("rig", "bench") if args.compare_sequencers else ("rig",)
    for name in ("step", "sine"):
        rows: dict[str, list] = {q: [] for q in sequencers}
        for i in range(args.runs):  # interleaved, so that both see the same host
            for seq in sequencers:
                o = _run(name, [f"duration_s={args.duration}"], tmp / f"{name}-{seq}-{i}.mcap", args.interface,
                         args.channel, sequencer=seq)
                m = o.report.metrics if o.report else {}
                rows[seq].append((m.get("deadline_miss_pct", float("nan")), m.get("latency_p50_us"),
                                  m.get("latency_p99_us"), m.get("host_stalls"), o.verdict,
                                  o.timing.get("bench_cpu_pct")))
        for seq, rs in rows.items():
            med = statistics.median(r[0] for r in rs)
            print(f"bench run {name} (setpoints and recording by the {seq}) x{args.runs} ({args.duration:g} s): "
                  f"median deadline_miss_pct {med:.2f}; "
                  + "; ".join(f"{r[0]:.2f} % p50 {r[1] or float('nan'):.0f} p99 {r[2] or float('nan'):.0f} us "
                              f"stalls {r[3]} bench CPU {r[5] or float('nan'):.1f} % {r[4]}" for r in rs))
    lockstep_figures(args, tmp)
    print(f"# loadavg after {open('/proc/loadavg').read().split()[:3]}")


def discrimination(args, tmp: Path) -> None:
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')} loadavg {open('/proc/loadavg').read().split()[:3]}; "
          f"{args.n} realtime runs each")
    print(f"{'profile':14s} {'controller':12s} PASS FAIL INVALID ABORTED")
    for name in args.profiles.split(","):
        eps = load_profile(name).controller.eps_inv
        for label, over in (("shipped", []), ("1/eps halved", [f"controller.eps_inv={eps / 2!r}"])):
            counts = dict.fromkeys(("PASS", "FAIL", "INVALID", "ABORTED"), 0)
            why: list[str] = []
            broke: dict[str, int] = {}  # INVALID: which budget line (or the watchdog), by the worst stall's process
            for i in range(args.n):
                path = tmp / f"d-{name}-{label[0]}-{i}.mcap"
                o = _run(name, over, path, args.interface, args.channel)
                counts[o.verdict] += 1
                if o.verdict == "ABORTED":  # kept, with its reason: an abort is never the host's doing
                    why.append(f"  ABORTED {path}: {o.aborted}")
                else:
                    path.unlink(missing_ok=True)
                if o.verdict == "INVALID":
                    for key in _invalid_causes(o):
                        broke[key] = broke.get(key, 0) + 1
                    if o.report is not None and not o.aborted:  # what its limits said, for the record only
                        key = "limits held" if o.report.passed else "limits broken"
                        broke[key] = broke.get(key, 0) + 1
                if o.verdict == "FAIL" and label == "shipped" and o.report is not None:
                    why.append("  FAIL: " + ", ".join(f"{r.limit.metric} {r.value:.4g} ({r.limit})"
                                                     for r in o.report.results if not r.passed))
            causes = ", ".join(f"{k} {v}" for k, v in sorted(broke.items()))
            print(f"{name:14s} {label:12s} {counts['PASS']:4d} {counts['FAIL']:4d} {counts['INVALID']:7d} "
                  f"{counts['ABORTED']:7d}" + (f"   INVALID by: {causes}" if causes else ""))
            for line in why:
                print(line)


def _invalid_causes(o) -> list[str]:
    """Why a run was INVALID: each budget line it broke (``longest_host_stall_s[plant-emulator]``: the
    worst stall's process), or ``watchdog`` (a driver watchdog the rig's stalls tripped)."""
    if o.report is None or o.aborted:
        return ["watchdog"]
    worst = (o.report.metrics.get("worst_host_stall") or {}).get("process", "?")
    return [f"{r.limit.metric}[{worst}]" for r in o.report.budget if not r.passed] or ["event"]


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
    o = _run("sine", [f"duration_s={seconds}"], out, interface, channel)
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
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')} loadavg {open('/proc/loadavg').read().split()[:3]}")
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
    for _t, ev in rec.events:
        if ev.get("kind") == MISSES_EVENT:
            first = ev.get("first_measured_tick") or 0
            for a, c in ev.get("ranges") or ():
                per_min[(a - first) // 300000] = per_min.get((a - first) // 300000, 0) + c
        elif ev.get("kind") == STALL_EVENT and ev["t_run_s"] >= 0:
            stalls[int(ev["t_run_s"] // 60)] = stalls.get(int(ev["t_run_s"] // 60), 0) + 1
    for minute in sorted(set(per_min) | set(stalls)):
        print(f"minute {minute}: {per_min.get(minute, 0)} deadline misses "
              f"({100 * per_min.get(minute, 0) / 300000:.2f} %), {stalls.get(minute, 0)} stalls")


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
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')} host {os.uname().nodename} {os.cpu_count()} CPUs, "
          f"loadavg {open('/proc/loadavg').read().split()[:3]}")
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


def _best_us(fn, n: int = 2000, repeat: int = 5) -> float:
    """Microseconds per call of ``fn`` (the best of ``repeat`` batches: the least disturbed by the host)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best * 1e6


def costs(args) -> None:
    """Where a tick's CPU time goes: each process's per-tick work, timed in this process (the best of
    several batches), next to the 200 us period. Sums per second show each process's CPU share."""
    from bench.driver.core import DriverConfig, DriverCore
    from bench.protocol import AliveCounter, Codec, frames
    from bench.recording.writer import RunWriter
    from plant_emulator.core import PlantConfig, PlantCore

    codec = Codec.load()
    prof = load_profile("sine")
    plant = PlantCore(codec, PlantConfig.from_profile(prof))
    drv = DriverCore(codec, DriverConfig())
    enc_id = codec.frame_id("EncoderFeedback", 1)
    cmd_id = codec.frame_id("MotorCommand", 1)
    state = {"n": 0, "t": 0.0}

    def plant_tick() -> None:
        state["n"] += 1
        state["t"] += 2e-4
        plant.integrate_to(state["t"])
        plant.tick = state["n"]
        plant.emit()

    n_calls = 2000 * 5 + 1
    enc_ctr, cmd_ctr = AliveCounter(), AliveCounter()
    encs = [frames.encoder_feedback(codec, i, 1000 + i, 1000, enc_ctr.next(), node_id=1)[1] for i in range(n_calls)]
    cmds = [frames.motor_command(codec, 0.1, i, cmd_ctr.next(), node_id=1)[1] for i in range(n_calls)]
    ci = {"plant": 0, "driver": 0}

    def plant_take() -> None:  # a fresh, valid command answering the current tick
        i = ci["plant"] = ci["plant"] + 1
        plant.tick = i
        plant.on_frame(cmd_id, cmds[i], 0.0)

    def driver_frame() -> None:  # a fresh encoder frame, the next tick
        i = ci["driver"] = ci["driver"] + 1
        drv.on_frame(enc_id, encs[i], i * 2e-4)

    enc = encs[0]
    cfg = resolve_bus_config(args.interface, args.channel)
    with open_bus(cfg) as bus, open_bus(cfg) as rx:
        send_us = _best_us(lambda: bus.send(enc_id, enc), n=500)
        rx.drain()
        recv_us = _best_us(lambda: rx.recv(0.0), n=500)
        drain_us = float("inf")
        for _ in range(5):
            for _ in range(500):
                bus.send(enc_id, enc)
            t = time.perf_counter()
            got = len(rx.drain())
            drain_us = min(drain_us, (time.perf_counter() - t) / max(got, 1) * 1e6)
    with tempfile.TemporaryDirectory() as d:
        w = RunWriter(Path(d) / "c.mcap", codec=codec, capture=True)
        rec_us = _best_us(lambda: w.frame(1, enc_id, enc))
        w.close()
        from bench.recording.rigcapture import RigCaptureWriter

        cap = RigCaptureWriter(Path(d) / "c.rig", loop_ids=frozenset({enc_id}), size_hint=64 << 20)
        cap_us = _best_us(lambda: cap.add(1.0, enc_id, enc))
        commit_us = _best_us(cap.commit)
        cap.close()
    rows = [("plant: integrate + emit one tick (RK4, encode)", _best_us(plant_tick), 5000),
            ("plant: take one motor command (E2E, decode)", _best_us(plant_take), 5000),
            ("driver: one encoder frame -> command (E2E, decode, QP, encode)", _best_us(driver_frame), 5000),
            ("any: send one frame on the bus", send_us, 5000 + 2000),
            ("any: poll the bus once (nothing queued)", recv_us, 0),
            ("bench: receive one queued frame (drain)", drain_us, 12800),
            ("bench: record one frame (capture)", rec_us, 12800),
            ("plant: record one frame (rig capture)", cap_us, 12800),
            ("plant: commit the rig capture (once a tick)", commit_us, 5000)]
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')} loadavg {open('/proc/loadavg').read().split()[:3]}; "
          f"control period 200 us")
    for what, us, per_s in rows:
        share = f"{us * per_s / 1e4:5.1f} % of a CPU" if per_s else ""
        print(f"{what:66s} {us:7.1f} us  {share}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--discrimination", action="store_true")
    ap.add_argument("--compare-sequencers", action="store_true",
                    help="also run each profile with the bench sending the setpoints and recording (the old way)")
    ap.add_argument("--n", type=int, default=10, help="--discrimination: runs per profile and controller")
    ap.add_argument("--profiles", default=",".join(p for p in SHIPPED if p in list_profiles()))
    ap.add_argument("--soak", type=float, default=None, metavar="SECONDS")
    ap.add_argument("--costs", action="store_true", help="CPU per tick of each process's work")
    ap.add_argument("--lockstep", action="store_true", help="lockstep ticks/s beside the ping-pong floor")
    ap.add_argument("--memory", action="store_true", help="max RSS of short vs long runs, side by side")
    ap.add_argument("--memory-runs", default="offline:10,offline:600,lockstep:10,lockstep:120",
                    help="--memory: mode:seconds,... (modes: offline, lockstep, realtime)")
    ap.add_argument("-i", "--interface")
    ap.add_argument("-c", "--channel")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-rt-"))
    if args.costs:
        costs(args)
    elif args.lockstep:
        lockstep_figures(args, tmp)
    elif args.discrimination:
        discrimination(args, tmp)
    elif args.soak:
        soak(args, tmp)
    elif args.memory:
        memory(args, tmp)
    else:
        side_by_side(args, tmp)


if __name__ == "__main__":
    main()
