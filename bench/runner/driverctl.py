"""The bench's exchanges with the driver around a run's stream (:mod:`bench.runner.run`).

Before the stream: meet the nodes (their heartbeats, refusing a protocol-version mismatch), take the
driver over in a session of the bench's own and send every parameter, each acknowledged. After it (or
after an abort): stop the driver, repeated until its heartbeat shows it is no longer ENABLED, and keep
recording the nodes' reactions for a moment.
"""

from __future__ import annotations

import time
from typing import Any

from bench.driver.core import MAX_TIMEOUT_S
from bench.errors import RunError
from bench.protocol import Codec
from bench.recording.writer import RunWriter
from bench.runner.node import BenchNode
from bench.session import BenchFrames

#: driver watchdogs in lockstep: the longest a driver accepts (wall-clock stalls must not change the run)
LOCKSTEP_WATCHDOG_S = MAX_TIMEOUT_S
STOP_RESEND_S = 0.02  # a stop not acknowledged by a heartbeat within this is sent again
SHUTDOWN_STOPS = 5


def driver_state(s: BenchNode) -> str | None:
    """The state in the driver's last heartbeat (None before the first)."""
    hb = s.heartbeats.get(s.node_id)
    return hb.state if hb is not None else None


def meet_nodes(s: BenchNode, codec: Codec, *, attach: bool, timeout_s: float) -> None:
    """Wait for the driver's heartbeat (and the plant's unless ``attach``); refuse another protocol version."""
    plant_node = codec.node_ids["PLANT"]
    need = [s.node_id] if attach else [s.node_id, plant_node]
    s.wait(lambda: all(n in s.heartbeats for n in need), timeout_s,
           "heartbeat from " + " and ".join("driver" if n == s.node_id else "plant" for n in need))
    for n in need:
        hb = s.heartbeats[n]
        if hb.protocol_version != codec.protocol_version:
            who = "driver" if n == s.node_id else "plant emulator"
            raise RunError(f"{who} (node {n}) speaks protocol version {hb.protocol_version}, this bench "
                           f"{codec.protocol_version}: refusing to enable")


def open_session(s: BenchNode, bf: BenchFrames, reply_timeout_s: float) -> None:
    """Take the driver over: stop it if a previous bench left it ENABLED (a stop needs no session),
    ask for a session, bind every later frame to the granted one, clear a latched FAULT."""
    if driver_state(s) == "ENABLED":
        send_stop(s, bf, "DISABLE", reply_timeout_s)
    s.grants.clear()
    s.send(bf.open_session())
    s.wait(lambda: any(bf.grant_matches(g) for g in s.grants), reply_timeout_s, "SessionGrant")
    grant = next(g for g in s.grants if bf.grant_matches(g))
    bf.start_session(grant.session)
    s.session = grant.session
    s.writer.event(time.time_ns(), "session_opened", session=grant.session, request_tag=grant.request_tag)
    if driver_state(s) == "FAULT":  # e.g. an attached driver left in FAULT: clear it (refused if the cause persists)
        s.send(bf.control("CLEAR_FAULT"))
        s.wait(lambda: driver_state(s) == "DISABLED", reply_timeout_s, "DISABLED driver before configuring")


def configure(s: BenchNode, bf: BenchFrames, *, lockstep: bool, reply_timeout_s: float) -> None:
    """Open the session, then send each parameter and wait for its ParamAck (RunError if refused)."""
    open_session(s, bf, reply_timeout_s)
    timeout = LOCKSTEP_WATCHDOG_S if lockstep else None
    for name, frame in bf.params(encoder_timeout_s=timeout, setpoint_timeout_s=timeout, lockstep=lockstep):
        s.acks.pop(name, None)
        s.send(frame)
        s.wait(lambda n=name: n in s.acks, reply_timeout_s, f"ParamAck for {name}")
        if s.acks[name] != "OK":
            raise RunError(f"driver refused parameter {name}: {s.acks[name]}")


def send_stop(s: BenchNode, bf: BenchFrames, command: str, timeout_s: float,
              resend_s: float = STOP_RESEND_S) -> None:
    """Send ``command`` (DISABLE or ESTOP) and repeat it every ``resend_s`` until the driver's
    heartbeat shows it is no longer ENABLED (a lost or refused stop frame is never the last word)."""
    deadline = time.monotonic() + timeout_s
    while True:
        s.send(bf.control(command))
        until = min(deadline, time.monotonic() + resend_s)
        while driver_state(s) == "ENABLED" and time.monotonic() < until:
            s.pump(max(0.0, min(0.005, until - time.monotonic())))
        if driver_state(s) != "ENABLED":
            return
        if time.monotonic() >= deadline:
            raise RunError(f"driver still ENABLED {timeout_s:g} s after {command} (sent repeatedly)")


def shutdown(bus: Any, bf: BenchFrames, writer: RunWriter, s: BenchNode | None = None) -> None:
    """Best effort: disable the driver whatever state the run is in (its watchdog would stop it anyway),
    repeated until a heartbeat shows it is not ENABLED (at most SHUTDOWN_STOPS times).
    ``bus`` records what it sends (:class:`WireTap`, under the bench's FaultyBus if any)."""
    try:
        for _ in range(SHUTDOWN_STOPS):
            bus.send(*bf.control("DISABLE"))
            writer.event(time.time_ns(), "shutdown_disable_sent")
            if s is None:
                return
            until = time.monotonic() + STOP_RESEND_S
            while time.monotonic() < until and driver_state(s) == "ENABLED":
                time.sleep(0.002)
                s.drain(check=False)
            if driver_state(s) != "ENABLED":
                return
    except Exception:  # noqa: BLE001 - the bus may be gone; the driver's setpoint watchdog still stops it
        pass


def linger(s: BenchNode, duration_s: float) -> None:
    """After an abort: keep recording what the nodes say (their watchdog reactions) for a moment."""
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            time.sleep(0.005)
            s.drain(check=False)
    except Exception:  # noqa: BLE001 - best effort: the bus may be gone
        pass
