"""The motor-driver role: :class:`DriverCore` on a bus, in real time.

Every received frame goes to the core at once (the control law runs when the encoder frame arrives,
like a driver's CAN interrupt); watchdogs and the heartbeat run every ``poll_period_s``. Times are
seconds since the loop started on the monotonic clock (``time.monotonic``), as is each frame's receive
time (:attr:`bench.transport.Frame.received_mono_s`), so the core can tell stale frames and no step of
the wall clock moves a watchdog. On stop the driver disables itself and says so in a last heartbeat.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bench.driver.core import DriverCore
from bench.protocol import Verdict
from bench.procutil import Stall, StallMeter
from bench.transport import Bus

log = logging.getLogger("bench.driver")


@dataclass
class DriverLoopStats:
    """Counters of one driver loop run."""

    frames_in: int = 0
    frames_out: int = 0
    commands: int = 0
    bad_frames: int = 0  # refused: E2E (CRC, length, counter), tick sequence, decoding, invalid values
    stale_frames: int = 0  # intact frames processed later than their stream's timeout
    stall_count: int = 0
    stall_total_s: float = 0.0
    stalls: list[Stall] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON form (``--stats-json``)."""
        return {"frames_in": self.frames_in, "frames_out": self.frames_out, "commands": self.commands,
                "bad_frames": self.bad_frames, "stale_frames": self.stale_frames,
                "stall_count": self.stall_count, "stall_total_s": self.stall_total_s,
                "stalls": [s.as_dict() for s in self.stalls]}


def run_driver(bus: Bus, core: DriverCore, should_stop: Callable[[], bool], *,
               poll_period_s: float = 0.001, clock: Callable[[], float] = time.monotonic,
               spin: bool = False) -> DriverLoopStats:
    """Serve the bus until ``should_stop()``; returns the loop's counters.

    ``clock``: the watchdogs' time base; it must be the clock of ``Frame.received_mono_s``
    (``time.monotonic``) and never the wall clock, which steps.

    ``spin``: poll the bus without sleeping (one core busy, but no wake-up latency: on a VM a
    wake-up costs tens of microseconds, a quarter of a 5 kHz period).
    """
    stats = DriverLoopStats()
    t0 = clock()
    next_poll = 0.0
    cmd_id = core.codec.frame_id("MotorCommand", core.node_id)
    send = bus.send
    meter = StallMeter(1.0 / core.cfg.control_rate_hz, "motor-driver", clock)
    while not should_stop():
        now = clock() - t0
        timeout = 0.0 if spin else max(0.0, next_poll - now)
        meter.before_wait(timeout)
        fr = bus.recv(timeout)
        meter.after_wait(fr.received_mono_s if fr is not None else None)
        now = clock() - t0
        if fr is not None:
            stats.frames_in += 1
            for fid, data in core.on_frame(fr.arbitration_id, fr.data, now, fr.received_mono_s - t0):
                send(fid, data)
                stats.frames_out += 1
                stats.commands += fid == cmd_id
        if now >= next_poll:
            next_poll = now + poll_period_s
            for fid, data in core.poll(now):
                send(fid, data)
                stats.frames_out += 1
            for t_ev, kind, detail in core.events:
                log.info("t=%.4f s %s %s", t_ev, kind, detail)
            core.events.clear()
    for fid, data in core.shutdown(clock() - t0):
        send(fid, data)
    stats.stalls, stats.stall_count, stats.stall_total_s = meter.stalls, meter.count, meter.total_s
    stats.stale_frames = sum(getattr(r, "counts", {}).get(Verdict.STALE, 0) for r in core.rx.values())
    stats.bad_frames = core.rejected_frames - stats.stale_frames
    return stats
