"""The plant-emulator role: :class:`PlantCore` on a bus, in realtime or lockstep.

realtime: tick n starts at wall time t0 + n*dt: the plant integrates up to it, sends EncoderFeedback n
(and PlantTruth, heartbeat), then waits for frames. A MotorCommand is applied on arrival: the state is
integrated up to the arrival instant (the frame's receive timestamp) with the old torque, then the new
torque is held (zero-order hold), like a real actuator; commands received before a tick began are taken
before that tick's encoder frame is sampled, even when this process was descheduled meanwhile. A tick that starts more than one period late (the host stalled the process) lets the emulation clock
slip by the stall instead of jumping the physics ahead (counted: overruns, slip_s). Measured:
latency from sending encoder n to receiving its command, deadline misses (ticks whose command was
not received before the next tick started, kept tick by tick) and loop stalls.

lockstep: tick n+1 starts only after the command for tick n arrived, and a tick at a setpoint boundary
(n % m == 0) only after setpoint n/m was seen on the bus, so the driver always has the same inputs as
in the offline simulator: the run is deterministic whatever the load. Simulated time, not wall time,
feeds the plant's own watchdog.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from bench.protocol.observer import SessionObserver
from bench.procutil import Stall, StallMeter, TickRanges
from bench.transport import Bus
from plant_emulator.core import PlantCore
from plant_emulator.errors import PlantError
from bench.recording.rigcapture import FLAG_DONE, FLAG_STARTED

#: after a recorded lockstep run's last tick: how long the plant waits for a frame between status commits
LINGER_POLL_S = 0.01

log = logging.getLogger("plant_emulator")


@dataclass
class PlantLoopStats:
    """Timing and counters of one plant loop run (JSON via :meth:`as_dict`).

    Deadline accounting (realtime): the command answering tick n is on time when it reached the plant
    (its receive timestamp) before tick n+1 began; ``missed_ticks`` lists the ticks whose command was
    not, as ``[first tick, count]`` ranges of absolute tick numbers (tick 0 is the plant's first).
    ``stalls`` are loop gaps longer than one control period (see :class:`bench.procutil.StallMeter`).
    """

    mode: str
    ticks: int = 0
    elapsed_s: float = 0.0
    late_cycles: int = 0
    skipped_ticks: int = 0  # lockstep never skips; realtime slips instead (overruns, slip_s)
    overruns: int = 0
    slip_s: float = 0.0
    commands_applied: int = 0
    command_timeouts: int = 0
    rejected_frames: int = 0
    torque_limit_violations: int = 0  # commands beyond the actuator's limit (clamped)
    invalid_commands: int = 0  # Enabled=0 with a non-zero torque (applied as zero)
    tau_applied_max_nm: float = 0.0  # largest |torque| the plant applied (never beyond rig.tau_limit_nm)
    bad_frames: int = 0  # commands that failed the E2E check (CRC, length, counter) or did not decode
    stale_commands: int = 0  # intact commands that arrived after their tick
    first_measured_tick: int | None = None
    latencies_s: list[float] = field(default_factory=list, repr=False)
    missed_ticks: TickRanges = field(default_factory=lambda: TickRanges(), repr=False)
    stalls: list[Stall] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """Summary figures: rate, late cycles, latency percentiles (microseconds), misses and stalls."""
        d: dict[str, Any] = {k: v for k, v in asdict(self).items()
                             if k not in ("latencies_s", "missed_ticks", "stalls")}
        d["achieved_rate_hz"] = self.ticks / self.elapsed_s if self.elapsed_s > 0 else math.nan
        d["late_cycle_pct"] = 100.0 * self.late_cycles / self.ticks if self.ticks else math.nan
        lat = np.asarray(self.latencies_s) * 1e6
        if lat.size:
            d["latency_p50_us"] = float(np.percentile(lat, 50))
            d["latency_p99_us"] = float(np.percentile(lat, 99))
            d["latency_max_us"] = float(lat.max())
        d["missed_ticks"] = self.missed_ticks.ranges
        d["stalls"] = [s.as_dict() for s in self.stalls]
        return d


def _send_all(bus: Bus, out: list[tuple[int, bytes]]) -> None:
    for fid, data in out:
        bus.send(fid, data)


def run_realtime(bus: Bus, plant: PlantCore, should_stop: Callable[[], bool], *,
                 clock: Callable[[], float] = time.monotonic, max_ticks: int | None = None,
                 spin: bool = False, capture: Any = None, sequencer: Any = None) -> PlantLoopStats:
    """Run against the wall clock until ``should_stop()`` (or ``max_ticks``).

    ``clock`` must be the clock of the bus's receive timestamps: a command is applied at the instant
    it was received (its timestamp), not when this process got round to reading it, so a plant
    descheduled for a moment does not change the emulated physics. ``spin``: poll instead of
    sleeping until the next tick or frame (exact tick starts and no wake-up latency for commands;
    keeps one core busy).

    ``capture`` (a :class:`bench.recording.rigcapture.RigCaptureWriter` fed by the bus's
    :class:`~plant_emulator.rigside.CaptureTap`): its status fields are kept current and committed once
    per tick (the driver's last heartbeat, the emulated tick, started/done). ``sequencer`` (a
    :class:`~plant_emulator.rigside.SetpointSequencer`): the profile's setpoints 1, 2, ... are sent from
    here, setpoint k just before the encoder frame of emulated tick k*m.
    """
    loop = _RealtimeLoop(bus, plant, clock, capture, sequencer)
    loop.run(should_stop, max_ticks, spin)
    stats = loop.stats
    stats.elapsed_s = clock() - loop.t0 - loop.t_measure if loop.measuring else 0.0
    stats.stalls = loop.meter.stalls
    return _plant_counters(stats, plant)


class _RealtimeLoop:
    """One realtime run: the state its loop (:meth:`run`) shares with the frames it takes (:meth:`take`).

    Loop time is ``clock() - t0``; tick n is due at loop time n*dt. Emulated time is 0 (the rig held at
    its initial state) until the run starts (the first setpoint), then loop time minus ``t_emu0``.
    """

    __slots__ = ("bus", "plant", "clock", "capture", "sequencer", "stats", "hb_id", "n_profile", "dt", "cmd_id",
                 "sp_id", "sent_at", "answered", "measuring", "t_measure", "meter", "t0", "n", "t_emu0")

    def __init__(self, bus: Bus, plant: PlantCore, clock: Callable[[], float], capture: Any,
                 sequencer: Any) -> None:
        """Set up: the frame ids the loop looks for, its figures, its stall meter, loop time 0."""
        self.bus, self.plant, self.clock, self.capture, self.sequencer = bus, plant, clock, capture, sequencer
        self.stats = PlantLoopStats("realtime")
        self.hb_id = plant.codec.frame_id("Heartbeat", plant.cfg.driver_node_id)
        self.n_profile = sequencer.n_ticks if sequencer is not None else None
        self.dt = plant.cfg.dt_s
        self.cmd_id = plant.command_frame_id
        self.sp_id = plant.codec.frame_id("TorqueSetpoint", plant.cfg.driver_node_id)
        self.sent_at: dict[int, float] = {}  # loop time each encoder frame went out, by its 16-bit seq
        self.answered = True  # the command answering the last tick emitted has arrived in time
        self.measuring = False  # the figures cover the run proper: from the first setpoint on the bus
        self.t_measure = 0.0
        self.meter = StallMeter(self.dt, "plant-emulator", clock)
        self.t0 = clock()
        self.n = 0  # the next tick to emit
        self.t_emu0: float | None = None  # loop time at which emulated time 0 began (the first setpoint)

    def run(self, should_stop: Callable[[], bool], max_ticks: int | None, spin: bool) -> None:
        """The loop: a due tick takes what arrived before it began, then emits; between ticks it waits.
        Timing-critical: attributes read into locals once; ``n``, ``t0`` kept in step for :meth:`take`."""
        bus, plant, clock, take, meter = self.bus, self.plant, self.clock, self.take, self.meter
        stats, sent_at, capture, sequencer = self.stats, self.sent_at, self.capture, self.sequencer
        dt, cmd_id, n_profile, t0, n = self.dt, self.cmd_id, self.n_profile, self.t0, self.n
        while not should_stop() and (max_ticks is None or n < max_ticks):
            now = clock() - t0
            t_tick = n * dt
            if now >= t_tick:
                late = 0
                if now >= t_tick + dt:  # more than a period late: the host stalled this process
                    slip = self._slip(now, t_tick)
                    t0, now, late = self.t0, now - slip, 1
                later = []  # what arrived before t_tick is the previous tick's: taken first; commands after it wait
                while (fr := bus.recv(0.0)) is not None:
                    if fr.arbitration_id == cmd_id and t_tick < fr.received_mono_s - t0 < t_tick + 1.0:
                        later.append(fr)
                    else:
                        take(fr, now)
                measuring = self.measuring
                if not self.answered and n:
                    late += 1
                    if measuring:
                        stats.missed_ticks.add(n - 1)
                t_emu0 = self.t_emu0
                plant.integrate_to(0.0 if t_emu0 is None else t_tick - t_emu0)
                plant.tick = n
                rel = n - stats.first_measured_tick if measuring else -1
                if sequencer is not None and (sp := sequencer.due(rel)) is not None:
                    bus.send(*sp)  # before the encoder frame: the driver has setpoint k for tick k*m
                out = plant.emit()
                sent_at[n & 0xFFFF] = clock() - t0
                _send_all(bus, out)
                _send_all(bus, plant.heartbeat(now))
                self.answered = False
                if capture is not None:
                    capture.loop_ns, capture.tick = int((t0 + now) * 1e9), max(rel, 0)
                    if n_profile is not None and rel >= n_profile and not capture.flags & FLAG_DONE:
                        capture.flags |= FLAG_DONE
                        capture.done_ns = capture.loop_ns  # the end of the judged window
                    capture.commit()
                n += 1
                self.n = n
                if measuring:
                    stats.ticks += 1
                    stats.late_cycles += late
                for fr in later:
                    take(fr, clock() - t0)
                # no `continue`: even when every tick is late (a slow host), take what arrived meanwhile
                now, t_tick = clock() - t0, n * dt
            timeout = 0.0 if spin else max(0.0, t_tick - now)
            meter.before_wait(timeout)
            fr = bus.recv(timeout)
            meter.after_wait(fr.received_mono_s if fr is not None else None)
            if fr is not None:
                take(fr, clock() - t0)
            if len(sent_at) > 64:
                for k in list(sent_at)[:-16]:
                    del sent_at[k]

    def _slip(self, now: float, t_tick: float) -> float:
        """Stall accounting for a tick that starts more than a period late; returns the slip (s).

        The host stalled this process (seen here: a pinned, spinning loop on an otherwise idle 2-vCPU VM
        loses 1-8 ms several times a second). The emulation clock slips instead of jumping the physics
        ahead with a stale command: the driver saw no encoder frame during the stall either."""
        slip = now - t_tick
        self.t0 += slip
        if self.measuring:
            self.stats.overruns += 1
            self.stats.slip_s += slip
        return slip

    def take(self, fr: Any, now: float) -> None:
        """One received frame: a command is applied at its receive instant (clamped to [t_s, now])."""
        fid = fr.arbitration_id
        if fid != self.cmd_id:
            if self.capture is not None and fid == self.hb_id:
                self.capture.driver_hb, self.capture.driver_hb_ns = bytes(fr.data), int(fr.received_mono_s * 1e9)
            if self.sequencer is not None:
                self.sequencer.on_frame(fid, fr.data)
            if not self.measuring and fid == self.sp_id:
                self._start(now)
            return
        plant, t_emu0 = self.plant, self.t_emu0
        t_loop = fr.received_mono_s - self.t0
        if not -1.0 < t_loop - now < 1.0:  # a timestamp not on this loop's clock: use the read time
            t_loop = now
        t_rx = 0.0 if t_emu0 is None else t_loop - t_emu0  # emulated time of arrival
        hi = 0.0 if t_emu0 is None else now - t_emu0
        if not plant.t_s <= t_rx <= hi:
            t_rx = plant.t_s if t_rx < plant.t_s else hi
        plant.integrate_to(t_rx)
        before = plant.commands_applied
        plant.on_frame(fid, fr.data, t_rx, t_rx - (now - t_loop) if t_loop < now else t_rx)
        if plant.commands_applied != before:
            seq = plant.last_command_seq
            t_sent = self.sent_at.pop(seq, None)
            if self.measuring:
                self.stats.commands_applied += 1
                if t_sent is not None:
                    self.stats.latencies_s.append(max(0.0, min(t_loop, now)) - t_sent)
            # on time: it reached the plant before the next tick began (however late it was read)
            n = self.n
            if t_sent is not None and seq == (n - 1) & 0xFFFF and t_loop <= n * self.dt:
                self.answered = True

    def _start(self, now: float) -> None:
        """The run starts (the first setpoint was heard): emulated time 0 is the next tick.

        The judge's t = 0 is the first encoder frame after the first setpoint. Until now the rig was held
        at its initial state, as in lockstep and offline runs (else a preloaded spring relaxes under the
        disabled driver's zero torque during the setup, and pushes come at the wrong time)."""
        self.measuring, self.t_measure = True, now
        self.stats.first_measured_tick = self.n
        self.t_emu0 = self.n * self.dt
        if self.sequencer is not None:
            self.sequencer.started()
        if self.capture is not None:
            self.capture.flags |= FLAG_STARTED


def run_lockstep(bus: Bus, plant: PlantCore, should_stop: Callable[[], bool], *, n_ticks: int,
                 setpoint_period_ticks: int, gate_setpoints: bool = True, stall_timeout_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, spin: bool = False,
                 sequencer: Any = None, capture: Any = None) -> PlantLoopStats:
    """Advance tick by tick, gated by the driver's commands (and the bench's setpoints).

    ``sequencer`` (:class:`~plant_emulator.rigside.SetpointSequencer`): the plant sends setpoints 1, 2,
    ... itself, setpoint k just before the encoder frame of tick k*m (the bench sends setpoint 0, which
    still gates tick 0): the bench is no longer a third process in every m-th round trip.

    ``capture`` (a :class:`bench.recording.rigcapture.RigCaptureWriter` fed by the bus's
    :class:`~plant_emulator.rigside.CaptureTap`): the plant records the run, as in realtime. Its status
    is committed once per tick (and while waiting); after the last tick the plant goes on recording
    what it hears (the bench's stop, the driver's answer) until it is stopped."""
    loop = _LockstepLoop(bus, plant, should_stop, stall_timeout_s, clock, spin, sequencer, capture)
    m = setpoint_period_ticks
    stats = loop.stats
    for n in range(n_ticks):
        if n % m == 0:
            k = n // m
            own = sequencer.due(n) if sequencer is not None and k > 0 else None  # None: no session seen
            if own is not None:
                bus.send(*own)  # this plant's own: in order before the encoder frame
            elif gate_setpoints and not loop.wait(lambda: loop.setpoints_seen > k, f"setpoint {k}"):
                break
            if k == 0:
                loop.started()
        plant.last_command_seq = None
        _send_all(bus, plant.emit())
        seq = n & 0xFFFF
        if not loop.wait(lambda: plant.last_command_seq == seq, f"motor command for tick {n}"):
            break
        stats.commands_applied += 1
        plant.advance()
        stats.ticks += 1
        if capture is not None:
            loop.commit(n + 1, done=n + 1 == n_ticks)
    stats.elapsed_s = clock() - (loop.t0 if loop.t_start is None else loop.t_start)  # the loop's, not the setup's
    if capture is not None:
        loop.linger()
    return _plant_counters(stats, plant)


class _LockstepLoop:
    """The handshake of a lockstep run: wait for a frame (a command, a setpoint), answering with heartbeats."""

    def __init__(self, bus: Bus, plant: PlantCore, should_stop: Callable[[], bool], stall_timeout_s: float,
                 clock: Callable[[], float], spin: bool, sequencer: Any, capture: Any = None) -> None:
        """Set up: the frame ids it looks for, the driver session's setpoint count, time 0."""
        self.bus, self.plant, self.should_stop, self.clock = bus, plant, should_stop, clock
        self.sequencer = sequencer  # follows the bench's session (its grant)
        self.capture = capture  # the rig's recording of the run (its status kept current), or None
        self.hb_id = plant.codec.frame_id("Heartbeat", plant.cfg.driver_node_id)
        self.tick = 0  # ticks of the profile run so far (the capture's progress)
        # recording: the loop instant in the capture's status stays within LINGER_POLL_S while waiting
        self.stall_timeout_s = stall_timeout_s
        self.poll_s = 0.0 if spin else LINGER_POLL_S if capture is not None else 0.05
        self.stats = PlantLoopStats("lockstep")
        self.node = plant.cfg.driver_node_id
        self.cmd_id = plant.command_frame_id
        self.sp_id = plant.codec.frame_id("TorqueSetpoint", self.node)
        self.grant_id = plant.codec.frame_id("SessionGrant", self.node)
        self.observer = SessionObserver(plant.codec)  # counts the setpoints the driver takes (its session's stream)
        self.setpoints_seen = 0
        self.t0 = clock()
        self.t_start: float | None = None  # when setpoint 0 was heard (tick 0 began)

    def wait(self, done: Callable[[], bool], what: str) -> bool:
        """Take frames until ``done()``; False when told to stop; :class:`PlantError` after a stall."""
        bus, plant, clock, should_stop = self.bus, self.plant, self.clock, self.should_stop
        observer, node, sequencer = self.observer, self.node, self.sequencer
        t_last = clock()
        while not done():
            if should_stop():
                return False
            fr = bus.recv(self.poll_s)
            if fr is None:
                if clock() - t_last > self.stall_timeout_s:
                    raise PlantError(f"lockstep tick {plant.tick}: no {what} for {self.stall_timeout_s:g} s")
                if self.capture is not None:  # alive, waiting: the bench's freeze watch reads this instant
                    self.commit(self.tick)
                continue
            t_last = clock()
            if self.capture is not None:
                self.note(fr)
            if fr.arbitration_id == self.sp_id and observer.valid("TorqueSetpoint", node, fr.data):
                self.setpoints_seen += 1
            elif fr.arbitration_id == self.grant_id:
                observer.valid("SessionGrant", node, fr.data)
                if sequencer is not None:
                    sequencer.on_frame(fr.arbitration_id, fr.data)
            elif fr.arbitration_id == self.cmd_id:
                plant.on_frame(fr.arbitration_id, fr.data, plant.t_s)
            _send_all(bus, plant.heartbeat(clock() - self.t0))
        return True

    def started(self) -> None:
        """Setpoint 0 is on the bus: tick 0 of the profile goes next (and the loop's figures start)."""
        self.t_start = self.clock()
        if self.sequencer is not None:
            self.sequencer.started()
        if self.capture is not None:
            self.capture.flags |= FLAG_STARTED
            self.commit(0)

    def commit(self, tick: int, done: bool = False) -> None:
        """The capture's status: ``tick`` ticks of the profile run (``done``: all of them), the loop instant."""
        cap = self.capture
        self.tick = cap.tick = tick
        cap.loop_ns = int(self.clock() * 1e9)
        if done:
            cap.flags |= FLAG_DONE
            cap.done_ns = cap.loop_ns  # the end of the judged window
        cap.commit()

    def linger(self) -> None:
        """After the last tick, until stopped: record what the bus carries (the bench's stop and the
        driver's answer), keep the driver's heartbeat and the loop instant in the capture's status
        (everything queued before that instant has been recorded), send the plant's heartbeats."""
        bus, clock, capture = self.bus, self.clock, self.capture
        while not self.should_stop():
            now = clock()
            while (fr := bus.recv(0.0)) is not None:
                self.note(fr)
            capture.loop_ns = int(now * 1e9)
            capture.commit()
            _send_all(bus, self.plant.heartbeat(now - self.t0))
            if (fr := bus.recv(LINGER_POLL_S)) is not None:
                self.note(fr)

    def note(self, fr: Any) -> None:
        """A frame heard while recording: the driver's heartbeat goes into the capture's status."""
        if fr.arbitration_id == self.hb_id:
            self.capture.driver_hb, self.capture.driver_hb_ns = bytes(fr.data), int(fr.received_mono_s * 1e9)


def _plant_counters(stats: PlantLoopStats, plant: PlantCore) -> PlantLoopStats:
    """Finish: the plant's own counters (timeouts, refused frames, torque limits) into the loop's figures."""
    stats.command_timeouts = plant.command_timeouts
    stats.rejected_frames = plant.rejected_frames
    stats.torque_limit_violations = plant.torque_limit_violations
    stats.invalid_commands = plant.invalid_commands
    stats.tau_applied_max_nm = plant.tau_applied_max_nm
    stats.stale_commands = plant.stale_commands
    stats.bad_frames = plant.rejected_frames - plant.stale_commands
    return stats
