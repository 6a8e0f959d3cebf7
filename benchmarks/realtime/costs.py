"""Where a tick's CPU time goes: each process's per-tick work, timed in one process."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from bench.profiles import load_profile
from bench.transport import open_bus, resolve_bus_config
from realtime.common import stamp


def _best_us(fn, n: int = 2000, repeat: int = 5) -> float:
    """Microseconds per call of ``fn`` (the best of ``repeat`` batches: the least disturbed by the host)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best * 1e6


def _tick_of(core):
    """One emulator tick of ``core`` at a time (integrate 200 us, emit), each call the next tick."""
    state = {"n": core.tick, "t": core.t_s}

    def tick() -> None:
        state["n"] += 1
        state["t"] += 2e-4
        core.integrate_to(state["t"])
        core.tick = state["n"]
        core.emit()

    return tick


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
    plant_tick = _tick_of(plant)
    link_tick = _tick_of(PlantCore(codec, PlantConfig.from_profile(load_profile("hold_push"))))  # Fig. 5, pushed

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
            ("plant, weighted link + pushes (hold_push): the same", _best_us(link_tick), 5000),
            ("plant: take one motor command (E2E, decode)", _best_us(plant_take), 5000),
            ("driver: one encoder frame -> command (E2E, decode, QP, encode)", _best_us(driver_frame), 5000),
            ("any: send one frame on the bus", send_us, 5000 + 2000),
            ("any: poll the bus once (nothing queued)", recv_us, 0),
            ("bench: receive one queued frame (drain)", drain_us, 12800),
            ("bench: record one frame (capture)", rec_us, 12800),
            ("plant: record one frame (rig capture)", cap_us, 12800),
            ("plant: commit the rig capture (once a tick)", commit_us, 5000)]
    print(f"# {stamp()}; control period 200 us")
    for what, us, per_s in rows:
        share = f"{us * per_s / 1e4:5.1f} % of a CPU" if per_s else ""
        print(f"{what:66s} {us:7.1f} us  {share}")
