"""The bench's own setpoint streams, for runs in which the rig does not run the sequence (see
:mod:`bench.runner.rigstream`; attached runs, runs with faults, ``sequencer="bench"``): realtime on the
wall clock at the profile's setpoint rate, lockstep gated by the driver's commands. Both raise
:class:`RunError` as the run's other streams do."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from bench.errors import RunError
from bench.procutil import Stall
from bench.profiles import Profile
from bench.runner.driverctl import driver_state
from bench.runner.node import BenchNode, check_enabled
from bench.session import BenchFrames

LOCKSTEP_TIMEOUT_S = 10.0  # the bench's own lockstep stall detection

Progress = Callable[[float], None] | None


def stream_realtime(s: BenchNode, bf: BenchFrames, profile: Profile, progress: Progress) -> None:
    """Setpoint 0 and ENABLE, then setpoint k at k setpoint periods on the wall clock (the bench's own
    stalls counted), checking the driver enabled and did not fault; until the plant ran the profile."""
    period = bf.setpoint_period_ticks * bf.dt_s
    n_sp = int(math.ceil(profile.n_ticks / bf.setpoint_period_ticks))
    s.send(bf.setpoint(0))
    t0 = s.t_profile_mono = time.monotonic()
    s.send(bf.control("ENABLE"))
    cpu0 = time.process_time()
    k = 1
    enabled_seen = False
    stall_end = -math.inf
    while k < n_sp:
        now = time.monotonic()
        due = t0 + k * period
        if now >= due:
            if now - due > period and due > stall_end:  # the bench itself did not keep its period
                s.bench_stalls.append(Stall("bench", due, now - due))  # (once: not per setpoint caught up)
                stall_end = now
            s.send(bf.setpoint(k))
            k += 1
            if progress is not None and k % 20 == 0:
                progress(k / n_sp)
            continue
        # Sleep to the next setpoint, then record what queued up meanwhile (the socket buffer holds
        # seconds of traffic): one wake-up per setpoint instead of one per frame leaves the CPUs
        # to the plant and the driver, whose loop is the one that must be on time.
        time.sleep(due - now)
        s.drain()
        hb = s.heartbeats.get(s.node_id)
        enabled_seen = check_enabled(driver_state(s), hb.fault_code if hb else "?", enabled_seen,
                                     time.monotonic() - t0)
    # The plant's clock may have slipped behind the wall clock (host stalls): hold the last setpoint
    # until the plant has run the whole profile (at most half the duration longer).
    end = t0 + n_sp * period
    give_up = end + 0.5 * profile.duration_s
    while time.monotonic() < end or (s.ticks_since_start < profile.n_ticks and time.monotonic() < give_up):
        time.sleep(period)
        if time.monotonic() >= end:
            s.send(bf.setpoint(n_sp - 1))
        s.drain()
    s.t_stream_end_mono = time.monotonic()
    s.cpu_pct = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - t0)


def stream_lockstep(s: BenchNode, bf: BenchFrames, profile: Profile, reply_timeout_s: float,
                    progress: Progress) -> None:
    """ENABLE, then setpoint 0, then setpoint k once the command for tick k*m - 1 is on the bus; until
    every tick's command was heard. (When the plant sends the setpoints it also records the run:
    :func:`bench.runner.rigstream.stream_by_rig`.)"""
    m = bf.setpoint_period_ticks
    n_ticks = profile.n_ticks
    s.send(bf.control("ENABLE"))
    s.wait(lambda: driver_state(s) == "ENABLED", reply_timeout_s, "ENABLED heartbeat")
    s.last_cmd_seq = None
    s.send(bf.setpoint(0))
    done_ticks = 0  # commands seen for ticks 0 .. done_ticks-1
    last_seen = None
    t_last = time.monotonic()
    while done_ticks < n_ticks:
        s.pump(0.05)
        if s.last_cmd_seq is not None and s.last_cmd_seq != last_seen:
            last_seen = s.last_cmd_seq
            done_ticks += 1
            t_last = time.monotonic()
            if done_ticks % m == 0 and done_ticks < n_ticks:
                s.send(bf.setpoint(done_ticks // m))
            if progress is not None and done_ticks % 100 == 0:
                progress(done_ticks / n_ticks)
        elif time.monotonic() - t_last > LOCKSTEP_TIMEOUT_S:
            raise RunError(f"lockstep stalled at tick {done_ticks}: no motor command for {LOCKSTEP_TIMEOUT_S:g} s")
        if driver_state(s) == "FAULT":
            raise RunError(f"driver faulted during the run: {s.heartbeats[s.node_id].fault_code}")
