"""The plant-emulator role: :class:`PlantCore` on a bus, in realtime or lockstep.

realtime: tick n starts at wall time t0 + n*dt: the plant integrates up to it, sends EncoderFeedback n
(and PlantTruth, heartbeat), then waits for frames. A MotorCommand is applied on arrival: the state is
integrated up to the arrival instant with the old torque, then the new torque is held (zero-order hold),
like a real actuator. A tick that starts more than one period late (the host stalled the process) lets the emulation clock
slip by the stall instead of jumping the physics ahead (counted: overruns, slip_s). Measured:
latency from sending encoder n to applying its command, and late cycles (ticks whose command was not
applied before the next tick started).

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

import numpy as np

from bench.protocol.observer import SessionObserver
from bench.transport import Bus
from plant_emulator.core import PlantCore
from plant_emulator.errors import PlantError

log = logging.getLogger("plant_emulator")


@dataclass
class PlantLoopStats:
    """Timing and counters of one plant loop run (JSON via :meth:`as_dict`)."""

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
    latencies_s: list[float] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, float | int | str]:
        """Summary figures: rate, late cycles, latency percentiles (microseconds)."""
        d: dict[str, float | int | str] = {k: v for k, v in asdict(self).items() if k != "latencies_s"}
        d["achieved_rate_hz"] = self.ticks / self.elapsed_s if self.elapsed_s > 0 else math.nan
        d["late_cycle_pct"] = 100.0 * self.late_cycles / self.ticks if self.ticks else math.nan
        lat = np.asarray(self.latencies_s) * 1e6
        if lat.size:
            d["latency_p50_us"] = float(np.percentile(lat, 50))
            d["latency_p99_us"] = float(np.percentile(lat, 99))
            d["latency_max_us"] = float(lat.max())
        return d


def _send_all(bus: Bus, out: list[tuple[int, bytes]]) -> None:
    for fid, data in out:
        bus.send(fid, data)


def run_realtime(bus: Bus, plant: PlantCore, should_stop: Callable[[], bool], *,
                 clock: Callable[[], float] = time.monotonic, max_ticks: int | None = None,
                 spin: bool = False) -> PlantLoopStats:
    """Run against the wall clock until ``should_stop()`` (or ``max_ticks``).

    ``spin``: poll instead of sleeping until the next tick or frame (exact tick starts and no
    wake-up latency for commands; keeps one core busy).
    """
    stats = PlantLoopStats("realtime")
    dt = plant.cfg.dt_s
    cmd_id = plant.command_frame_id
    sp_id = plant.codec.frame_id("TorqueSetpoint", plant.cfg.driver_node_id)
    sent_at: dict[int, float] = {}
    answered = True
    measuring = False  # the figures cover the run proper: from the first setpoint on the bus
    t_measure = 0.0
    t0 = clock()
    n = 0
    while not should_stop() and (max_ticks is None or n < max_ticks):
        now = clock() - t0
        t_tick = n * dt
        if now >= t_tick:
            late = 0
            if now >= t_tick + dt:
                # More than a period late: the host stalled this process (seen here: a pinned, spinning
                # loop on an otherwise idle 2-vCPU VM loses 1-8 ms several times a second). Let the
                # emulation clock slip instead of jumping the physics ahead with a stale command:
                # the driver saw no encoder frame during the stall either. Counted and reported.
                slip = now - t_tick
                t0 += slip
                now -= slip
                late = 1
                if measuring:
                    stats.overruns += 1
                    stats.slip_s += slip
            if not answered and n:
                late += 1
            plant.integrate_to(t_tick)
            plant.tick = n
            out = plant.emit()
            sent_at[n & 0xFFFF] = clock() - t0
            _send_all(bus, out)
            _send_all(bus, plant.heartbeat(now))
            answered = False
            n += 1
            if measuring:
                stats.ticks += 1
                stats.late_cycles += late
            # no `continue`: even when every tick is late (a slow host), take what arrived meanwhile
            now, t_tick = clock() - t0, n * dt
        fr = bus.recv(0.0 if spin else max(0.0, t_tick - now))
        if fr is None:
            continue
        if fr.arbitration_id != cmd_id:
            if not measuring and fr.arbitration_id == sp_id:
                measuring, t_measure = True, clock() - t0
            continue
        t_rx = clock() - t0
        plant.integrate_to(t_rx)
        before = plant.commands_applied
        plant.on_frame(fr.arbitration_id, fr.data, t_rx, fr.received_mono_s - t0)
        if plant.commands_applied != before:
            seq = plant.last_command_seq
            t_sent = sent_at.pop(seq, None)
            if measuring:
                stats.commands_applied += 1
                if t_sent is not None:
                    stats.latencies_s.append(t_rx - t_sent)
            if t_sent is not None and seq == (n - 1) & 0xFFFF:
                answered = True
        if len(sent_at) > 64:
            for k in list(sent_at)[:-16]:
                del sent_at[k]
    stats.elapsed_s = clock() - t0 - t_measure if measuring else 0.0
    stats.command_timeouts = plant.command_timeouts
    stats.rejected_frames = plant.rejected_frames
    stats.torque_limit_violations = plant.torque_limit_violations
    stats.invalid_commands = plant.invalid_commands
    stats.tau_applied_max_nm = plant.tau_applied_max_nm
    return stats


def run_lockstep(bus: Bus, plant: PlantCore, should_stop: Callable[[], bool], *, n_ticks: int,
                 setpoint_period_ticks: int, gate_setpoints: bool = True, stall_timeout_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, spin: bool = False) -> PlantLoopStats:
    """Advance tick by tick, gated by the driver's commands (and the bench's setpoints)."""
    stats = PlantLoopStats("lockstep")
    codec = plant.codec
    cmd_id = plant.command_frame_id
    sp_id = codec.frame_id("TorqueSetpoint", plant.cfg.driver_node_id)
    grant_id = codec.frame_id("SessionGrant", plant.cfg.driver_node_id)
    node = plant.cfg.driver_node_id
    observer = SessionObserver(codec)  # counts the setpoints the driver takes (its session's stream)
    setpoints_seen = 0
    t0 = clock()

    def wait(done: Callable[[], bool], what: str) -> bool:
        nonlocal setpoints_seen
        t_last = clock()
        while not done():
            if should_stop():
                return False
            fr = bus.recv(0.0 if spin else 0.05)
            if fr is None:
                if clock() - t_last > stall_timeout_s:
                    raise PlantError(f"lockstep tick {plant.tick}: no {what} for {stall_timeout_s:g} s")
                continue
            t_last = clock()
            if fr.arbitration_id == sp_id and observer.valid("TorqueSetpoint", node, fr.data):
                setpoints_seen += 1
            elif fr.arbitration_id == grant_id:
                observer.valid("SessionGrant", node, fr.data)
            elif fr.arbitration_id == cmd_id:
                plant.on_frame(fr.arbitration_id, fr.data, plant.t_s)
            _send_all(bus, plant.heartbeat(clock() - t0))
        return True

    for n in range(n_ticks):
        if gate_setpoints and n % setpoint_period_ticks == 0:
            k = n // setpoint_period_ticks
            if not wait(lambda: setpoints_seen > k, f"setpoint {k}"):
                break
        plant.last_command_seq = None
        _send_all(bus, plant.emit())
        seq = n & 0xFFFF
        if not wait(lambda: plant.last_command_seq == seq, f"motor command for tick {n}"):
            break
        stats.commands_applied += 1
        plant.advance()
        stats.ticks += 1
    stats.elapsed_s = clock() - t0
    stats.command_timeouts = plant.command_timeouts
    stats.rejected_frames = plant.rejected_frames
    stats.torque_limit_violations = plant.torque_limit_violations
    stats.invalid_commands = plant.invalid_commands
    stats.tau_applied_max_nm = plant.tau_applied_max_nm
    return stats
