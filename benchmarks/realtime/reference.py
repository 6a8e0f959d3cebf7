"""The yardsticks: the host's stall floor, the minimal two-process 5 kHz loop and the minimal lockstep
ping-pong on the same bus (none of them a product path)."""

from __future__ import annotations

import multiprocessing as mp
import os
import time

from bench.transport import open_bus, resolve_bus_config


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
