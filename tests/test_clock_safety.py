"""Watchdogs run on the monotonic clock (issue 12, item 5): the wall clock may step, the driver may not care.

The real driver loop (:func:`bench.driver.process.run_driver`, default clock) serves a :class:`DriverCore`
in a thread behind :mod:`bench.transport` on python-can's in-process ``virtual`` bus. The test is the bench:
it opens a session and enables the driver through the real protocol, then streams setpoints and encoder
frames (each encoder frame waits for the MotorCommand that answers it, so the stream is paced by the
driver, not by sleeps). ``time.time`` is stepped by 10 s mid-run (everything that reads it sees the step:
the virtual bus's receive stamps too). Then the setpoints stop while encoder frames keep coming, and the
driver must fault SETPOINT_TIMEOUT, seen in its heartbeat frames on the bus.

A driver timing its watchdogs on the wall clock fails both ways: stepped back 10 s it stays ENABLED for
10 s after the last setpoint (the wait below gives up first), stepped forward it faults at once although
setpoints and encoder frames never stopped.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from bench.driver.core import DriverConfig, DriverCore
from bench.driver.process import run_driver
from bench.protocol import Codec, frames
from bench.transport import Bus, Frame, open_bus, resolve_bus_config

CODEC = Codec.load()
NODE = 1
REQUEST_TAG = 0x2A
TIMEOUT_S = 0.5  # setpoint and encoder timeouts: generous, the test's stream runs on a loaded host
STEP_S = 10.0  # the wall-clock step
WAIT_S = 8.0  # bound of every wait; < STEP_S, so a wall-clock driver stepped back cannot fault in time
HB_ID = CODEC.frame_id("Heartbeat", NODE)
GRANT_ID = CODEC.frame_id("SessionGrant", NODE)
CMD_ID = CODEC.frame_id("MotorCommand", NODE)


class SteppedWallClock:
    """``time.time`` with a step the test can set (the real wall clock plus ``offset_s``)."""

    def __init__(self, real: Callable[[], float]) -> None:
        self.real = real
        self.offset_s = 0.0

    def __call__(self) -> float:
        return self.real() + self.offset_s


@pytest.fixture
def wall(monkeypatch) -> SteppedWallClock:
    """Step the wall clock for every reader: ``time.time`` and any loop whose default clock is it
    (a default argument holds the function object itself, which patching the module does not reach)."""
    real = time.time
    clk = SteppedWallClock(real)
    monkeypatch.setattr(time, "time", clk)
    for fn in (run_driver,):
        for name, default in (fn.__kwdefaults__ or {}).items():
            if default is real:
                monkeypatch.setitem(fn.__kwdefaults__, name, clk)
    return clk


class BenchSide:
    """The bench's half of the protocol, on its own bus."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.heartbeats: list[frames.HeartbeatFrame] = []
        self.session = 0
        self._ctl_seq = 0
        self._setpoints = 0
        self._enc_seq = 0

    def _until(self, pick: Callable[[Frame], Any], what: str) -> Any:
        """Read frames (keeping every heartbeat) until ``pick(frame)`` is truthy; at most WAIT_S."""
        deadline = time.monotonic() + WAIT_S
        while (left := deadline - time.monotonic()) > 0:
            fr = self.bus.recv(min(left, 0.1))
            if fr is None:
                continue
            if fr.arbitration_id == HB_ID:
                self.heartbeats.append(frames.parse_heartbeat(CODEC, fr.data))
            got = pick(fr)
            if got:
                return got
        raise AssertionError(f"no {what} within {WAIT_S:g} s")

    def open_session(self) -> None:
        self.bus.send(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=NODE, session=REQUEST_TAG))
        grant = self._until(lambda fr: fr.arbitration_id == GRANT_ID
                            and frames.parse_session_grant(CODEC, fr.data), "SessionGrant")
        assert grant.request_tag == REQUEST_TAG
        self.session = grant.session

    def control(self, command: str) -> None:
        self._ctl_seq += 1
        self.bus.send(*frames.driver_control(CODEC, command, self._ctl_seq, node_id=NODE, session=self.session))

    def wait_state(self, state: str) -> frames.HeartbeatFrame:
        return self._until(lambda fr: fr.arbitration_id == HB_ID and self.heartbeats[-1].state == state
                           and self.heartbeats[-1], f"heartbeat {state}")

    def tick(self, *, setpoint: bool) -> frames.MotorCommandFrame:
        """(A setpoint, then) one encoder frame; returns the MotorCommand that answers it."""
        if setpoint:
            self.bus.send(*frames.torque_setpoint(CODEC, 2.0, 0.0, 0.0, self._setpoints, node_id=NODE,
                                                  session=self.session))
            self._setpoints += 1
        seq = self._enc_seq & 0xFFFF
        self._enc_seq += 1
        self.bus.send(*frames.encoder_feedback(CODEC, seq, 1000, 990, seq % 16, node_id=NODE))

        def answer(fr: Frame) -> frames.MotorCommandFrame | None:
            if fr.arbitration_id != CMD_ID:
                return None
            cmd = frames.parse_motor_command(CODEC, fr.data)
            return cmd if cmd.echo_seq == seq else None

        return self._until(answer, f"MotorCommand for encoder frame {seq}")

    def faults(self) -> list[frames.HeartbeatFrame]:
        return [hb for hb in self.heartbeats if hb.state == "FAULT"]


class AgedSetpoints:
    """The driver's bus, except that every TorqueSetpoint arrives as if it had waited ``age_s`` in the
    receive queue (both of its receive times moved back, as a descheduled driver would find it)."""

    def __init__(self, inner: Bus, age_s: float) -> None:
        self.inner, self.age_s = inner, age_s
        self.setpoint_id = CODEC.frame_id("TorqueSetpoint", NODE)

    def send(self, fid: int, data: bytes) -> None:
        self.inner.send(fid, data)

    def recv(self, timeout_s: float | None) -> Frame | None:
        fr = self.inner.recv(timeout_s)
        if fr is not None and fr.arbitration_id == self.setpoint_id:
            fr = fr._replace(timestamp_s=fr.timestamp_s - self.age_s, received_mono_s=fr.received_mono_s - self.age_s)
        return fr


@contextmanager
def driver_on_virtual_bus(wrap: Callable[[Bus], Any] = lambda bus: bus) -> Iterator[tuple[BenchSide, DriverCore]]:
    """The real driver loop in a thread (its default clock), and the bench's side of the bus."""
    cfg = resolve_bus_config("virtual", f"sea_clock_{uuid.uuid4().hex}")
    core = DriverCore(CODEC, DriverConfig(node_id=NODE, setpoint_timeout_s=TIMEOUT_S, encoder_timeout_s=TIMEOUT_S))
    stop = threading.Event()
    errors: list[BaseException] = []
    with open_bus(cfg) as driver_bus, open_bus(cfg) as bench_bus:
        def serve() -> None:
            try:
                run_driver(wrap(driver_bus), core, stop.is_set)
            except BaseException as exc:  # noqa: BLE001 - reported by the test below
                errors.append(exc)

        thread = threading.Thread(target=serve, name="driver", daemon=True)
        thread.start()
        try:
            yield BenchSide(bench_bus), core
        finally:
            stop.set()
            thread.join(WAIT_S)
    assert not thread.is_alive(), "driver loop did not stop"
    assert not errors, f"driver loop raised {errors[0]!r}"


@pytest.mark.parametrize("step_s", [-STEP_S, STEP_S], ids=["wall-clock-back-10s", "wall-clock-forward-10s"])
def test_wall_clock_step_does_not_move_the_watchdogs(wall, step_s):
    """Back: the setpoints stop at the step (the attack of issue 12); the driver must still fault in time.
    Forward: the stream goes on across the step; the driver must not fault until the setpoints stop."""
    with driver_on_virtual_bus() as (bench, core):
        bench.open_session()
        bench.control("ENABLE")
        bench.wait_state("ENABLED")
        for _ in range(20):
            assert bench.tick(setpoint=True).enabled

        wall.offset_s += step_s  # nothing of the test's is in flight: every frame sent has been answered
        if step_s > 0:
            for _ in range(20):
                cmd = bench.tick(setpoint=True)
                assert cmd.enabled and not bench.faults(), (
                    f"wall clock stepped {step_s:+g} s: driver left ENABLED while setpoints and encoder "
                    f"frames kept coming ({bench.faults()[:1] or core.fault_code})")

        # the setpoints stop; encoder frames continue (so the cause can only be the setpoint watchdog)
        deadline = time.monotonic() + WAIT_S
        while not bench.faults():
            assert time.monotonic() < deadline, (
                f"wall clock stepped {step_s:+g} s: driver still {bench.heartbeats[-1].state} {WAIT_S:g} s "
                f"after the last setpoint (setpoint timeout {TIMEOUT_S:g} s)")
            bench.tick(setpoint=False)
        assert bench.faults()[0].fault_code == "SETPOINT_TIMEOUT"
        assert not bench.tick(setpoint=False).enabled  # and it commands as a faulted driver


def test_driver_loop_refuses_setpoints_that_waited_past_their_timeout():
    """The loop hands the core each frame's receive time on the core's own clock: a setpoint that sat in
    the queue longer than the setpoint timeout is stale, never used, so only stale ones end in a fault.
    (A loop mixing the wall-clock stamp with monotonic loop time would take them all as fresh.)"""
    with driver_on_virtual_bus(lambda bus: AgedSetpoints(bus, 2 * TIMEOUT_S)) as (bench, core):
        bench.open_session()
        bench.control("ENABLE")
        bench.wait_state("ENABLED")
        deadline = time.monotonic() + WAIT_S
        while not bench.faults():
            assert time.monotonic() < deadline, (
                f"driver still {bench.heartbeats[-1].state} {WAIT_S:g} s into a stream of setpoints that each "
                f"waited {2 * TIMEOUT_S:g} s (setpoint timeout {TIMEOUT_S:g} s): stale setpoints were used")
            assert bench.tick(setpoint=True).tau_m_nm == 0.0  # no stale tau_d is ever commanded
        assert bench.faults()[0].fault_code == "SETPOINT_TIMEOUT"
