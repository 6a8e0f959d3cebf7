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
from dataclasses import dataclass

from bench.driver.core import DriverCore
from bench.transport import Bus

log = logging.getLogger("bench.driver")


@dataclass
class DriverLoopStats:
    """Counters of one driver loop run."""

    frames_in: int = 0
    frames_out: int = 0
    commands: int = 0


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
    while not should_stop():
        now = clock() - t0
        fr = bus.recv(0.0 if spin else max(0.0, next_poll - now))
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
    return stats
