"""The motor driver's logic, pure: frames and times in, frames out (no I/O, no clock).

The driver process (:mod:`bench.driver.process`), the offline simulator and the tests all run this
same object, so a lockstep bus run and an offline run are the same computation.

State machine (heartbeat ``State``): DISABLED -> ENABLED only on a valid DriverControl ENABLE;
ENABLED -> DISABLED on DISABLE; any state -> FAULT on ESTOP or a watchdog. FAULT latches until a
CLEAR_FAULT that is refused while its cause is still present. Outside ENABLED the driver commands
exactly zero torque, but it still answers every valid encoder frame (so the plant's command watchdog
sees a live driver) and keeps its rate estimator running.

Sessions (docs/architecture.md, "Safety rules"): the bench asks for a session with DriverControl
OPEN_SESSION (refused while ENABLED) and the driver grants a new one (SessionGrant); its value is bound
into the CRC of every setpoint, parameter and control frame, so no frame of another session or node
is ever taken. In a session:
- ESTOP and DISABLE are honoured whenever they are genuine for this node (valid CRC, this session or
  no session), whatever their sequence number: a request for less energy never waits for order;
- ENABLE and CLEAR_FAULT need a sequence number above every one accepted in the session (a replay
  never raises the energy), ParamSet likewise (12-bit sequence);
- a setpoint is used only if it is the next of the session's stream (12 freshness bits in the CRC);
- ENABLE never resumes an old tau_d: without a setpoint within the setpoint timeout before it, the
  driver commands zero torque until a fresh one arrives (and faults SETPOINT_TIMEOUT if none does);
  DISABLE, FAULT and a new session forget the setpoint.

Watchdogs are fed only by frames that pass the AUTOSAR E2E check (CRC, alive counter) and, for
encoder frames, a strictly advancing tick sequence:
- setpoint: ENABLED and no valid setpoint for ``setpoint_timeout_s`` -> FAULT SETPOINT_TIMEOUT
  (SETPOINT_INVALID when intact setpoints kept coming but asked for |tau_d| > tau_max);
- encoder: ENABLED and no valid encoder frame for ``encoder_timeout_s`` -> FAULT ENCODER_TIMEOUT
  (checked on every frame and in :meth:`poll`).
Parameters change only while DISABLED and only in range; every ParamSet gets a ParamAck.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from bench.control import dob_cutoff_hz, pd_gains, theta_delta_from_counts
from bench.driver.law import TorqueLaw
from bench.driver.params import MAX_E2E_DELTA, MAX_TIMEOUT_S, PARAMS, check_param, param_value, with_param
from bench.errors import ConfigError, ProtocolError
from bench.protocol import AliveCounter, Codec, FrameCounter, Verdict, frames
from plant_emulator.models import LockedParams

__all__ = ["DISABLED", "ENABLED", "FAULT", "FRESH_SLACK_S", "MAX_E2E_DELTA", "MAX_TIMEOUT_S", "PARAMS",
           "DriverConfig", "DriverCore", "check_param", "param_value", "with_param"]

Out = list[tuple[int, bytes]]

DISABLED, ENABLED, FAULT = "DISABLED", "ENABLED", "FAULT"
#: the nominal rig (the plant's own defaults): what a driver's model is before any ParamSet
_NOMINAL = LockedParams()
_PD_KP, _PD_KD = pd_gains(_NOMINAL.J_kgm2, _NOMINAL.b_nms, _NOMINAL.k_nm_per_rad)


@dataclass(frozen=True)
class DriverConfig:
    """Driver parameters (SI). Those with a ParamSet id can be changed over the bus while disabled."""

    node_id: int = 1
    eps_inv: float = 900.0
    tau_max: float = 30.0
    J_kgm2: float = _NOMINAL.J_kgm2
    b_nms: float = _NOMINAL.b_nms
    k_nm_per_rad: float = _NOMINAL.k_nm_per_rad
    feedforward: bool = False
    rate_cutoff_hz: float = 1000.0
    counts_per_rev: int = 2**18
    setpoint_timeout_s: float = 0.005
    encoder_timeout_s: float = 0.0006
    e2e_max_delta: int = 2
    telemetry_decimation: int = 5
    control_rate_hz: float = 5000.0
    heartbeat_period_s: float = 0.02
    Q: tuple[float, float, float] = (1.0, 0.0, 1.0)  # CLF weight (Q11, Q12, Q22); identity: eq. (45)
    #: lockstep: ticks per setpoint; tick n is answered only once setpoint n // m has arrived (0: off)
    lockstep_period_ticks: int = 0
    #: the controller: index of ``bench.control.CONTROLLER_KINDS`` (0 res_clf_qp, 1 pd, 2 pd_dob)
    controller_kind: int = 0
    #: PD gains (pd, pd_dob; N m per N m, s) and the DOB's Q-filter cutoff (Hz): the tuning rule's defaults
    pd_kp: float = _PD_KP
    pd_kd: float = _PD_KD
    dob_cutoff_hz: float = dob_cutoff_hz()
    #: the first session this driver grants (then +1 per OPEN_SESSION, never 0 in the low byte); a real
    #: driver starts at a random value on every boot (the driver process does), so a frame recorded
    #: before a reboot does not match; offline and lockstep runs use this fixed one (deterministic)
    first_session: int = 0x5EA1


FRESH_SLACK_S = 1e-7  # timeouts travel as float32: 0.0002 s arrives as 1.99999995e-4 s


def _valid_session(s: int) -> int:
    """``s`` modulo 2^16, moved on to the next value whose low byte is not 0 (0: "no session")."""
    s &= 0xFFFF
    return s if s & 0xFF else (s + 1) & 0xFFFF


class DriverCore:
    """The driver node: feed it every bus frame with :meth:`on_frame`, call :meth:`poll` now and then."""

    def __init__(self, codec: Codec, config: DriverConfig | None = None) -> None:
        self.codec = codec
        self.cfg = config or DriverConfig()
        self.node_id = self.cfg.node_id
        self.state = DISABLED
        self.fault_code = "NONE"
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.foreign_frames = 0
        self.late_cycles = 0
        self.decode_errors = 0
        self.bad_sequence = 0
        self.invalid_setpoints = 0
        self.control_rejected = 0  # DriverControl frames refused (CRC, node, session, sequence)
        self.param_rejected = 0  # ParamSet frames refused (CRC, session, sequence)
        self.session = 0  # 0: no session granted yet
        self._next_session = _valid_session(self.cfg.first_session)
        self._ctl_seq = 0  # highest DriverControl Seq accepted in the session
        self._param_seq = -1  # highest ParamSet seq accepted in the session
        self._ticks = 0  # encoder ticks since start (unwrapped Seq)
        self._valid_setpoints = 0
        self._held: tuple[Any, int, int, float] | None = None  # lockstep: encoder frame waiting for its setpoint
        self._last_invalid_setpoint_s: float | None = None
        self._hb_counter = AliveCounter()
        self._cmd_counter = AliveCounter()
        self._ack_counter = AliveCounter()
        self._last_hb_s = -math.inf
        self._last_setpoint_s: float | None = None
        self._last_encoder_s: float | None = None
        self._last_seq: int | None = None
        self._grant_counter = AliveCounter()
        self._tau_d: tuple[float, float, float] | None = None  # None: no usable setpoint (command zero)
        self._sp_tick = 0  # the tick (unwrapped encoder count - 1) at which the held setpoint arrived
        self._sp_interval = 0  # ticks between the last two setpoints (realtime: caps the extrapolation)
        self._telemetry_count = 0
        self._ids = ids = {name: codec.frame_id(name, self.node_id) for name in
               ("EncoderFeedback", "TorqueSetpoint", "DriverControl", "ParamSet")}
        self._dispatch = {
            ids["EncoderFeedback"]: self._on_encoder,
            ids["TorqueSetpoint"]: self._on_setpoint,
            ids["DriverControl"]: self._on_control,
            ids["ParamSet"]: self._on_param,
        }
        self._own_ids = {codec.frame_id(n, self.node_id) for n in
                         ("MotorCommand", "ParamAck", "DriverTelemetry", "Heartbeat")}
        self._build()

    # ---------------------------------------------------------------- configuration
    def _build(self) -> None:
        """(Re)build the controller and the rate estimator from the configuration."""
        c = self.cfg
        self.law = TorqueLaw(c, self.codec.spec("MotorCommand").by_name["TauM"].resolution,
                             self.codec.signal_range("DriverTelemetry", "TauS"))
        self.controller = self.law.ctrl
        self.estimator = self.law.estimator
        rx = getattr(self, "rx", None)
        if rx is None:  # receivers live as long as the driver: their counts are "since start"
            mk = self.codec.e2e_receiver
            self.rx = {
                "EncoderFeedback": mk("EncoderFeedback", node_id=self.node_id),
                "TorqueSetpoint": mk("TorqueSetpoint", node_id=self.node_id, session=self.session),
            }
        for r in self.rx.values():
            r.max_delta = c.e2e_max_delta
        # a frame older than its stream's timeout when it is processed is stale, never used
        self.rx["EncoderFeedback"].max_age_s = c.encoder_timeout_s
        self.rx["TorqueSetpoint"].max_age_s = c.setpoint_timeout_s

    @property
    def rejected_frames(self) -> int:
        """Frames refused: failed E2E checks, bad tick sequence, undecodable payloads, wrong session."""
        return (sum(r.rejected for r in self.rx.values()) + self.bad_sequence + self.decode_errors
                + self.invalid_setpoints + self.control_rejected + self.param_rejected)

    def _event(self, now_s: float, kind: str, **detail: Any) -> None:
        self.events.append((now_s, kind, detail))

    def fault(self, now_s: float, code: str) -> None:
        """Enter FAULT with ``code`` (latched until a successful CLEAR_FAULT)."""
        if self.state != FAULT:
            self._event(now_s, "fault", code=code, previous=self.state)
        self.state = FAULT
        self.fault_code = code
        self._tau_d = None

    # ---------------------------------------------------------------- frame handling
    def on_frame(self, arbitration_id: int, data: bytes, now_s: float, received_s: float | None = None) -> Out:
        """Handle one bus frame seen at ``now_s`` (received at ``received_s``); return frames to send."""
        handler = self._dispatch.get(arbitration_id)
        if handler is None:
            if arbitration_id not in self._own_ids:
                self.foreign_frames += 1
            return []
        return handler(data, now_s, received_s)

    def _setpoint_fresh(self, now_s: float) -> bool:
        t = self._last_setpoint_s
        return t is not None and now_s - t <= self.cfg.setpoint_timeout_s + FRESH_SLACK_S

    def _encoder_fresh(self, now_s: float) -> bool:
        t = self._last_encoder_s
        return t is not None and now_s - t <= self.cfg.encoder_timeout_s + FRESH_SLACK_S

    def _check_watchdogs(self, now_s: float) -> None:
        if self.state != ENABLED:
            return
        if not self._setpoint_fresh(now_s):
            invalid = self._last_invalid_setpoint_s
            stale = self._last_setpoint_s
            self.fault(now_s, "SETPOINT_INVALID" if invalid is not None and (stale is None or invalid > stale)
                       else "SETPOINT_TIMEOUT")
        elif not self._encoder_fresh(now_s):
            self.fault(now_s, "ENCODER_TIMEOUT")

    def _on_encoder(self, data: bytes, now_s: float, received_s: float | None) -> Out:
        if self.rx["EncoderFeedback"].check(data, now_s, received_s) is not Verdict.OK:
            self._check_watchdogs(now_s)
            return []
        try:
            s = self.codec.decode(self._ids["EncoderFeedback"], data).signals
        except ProtocolError:
            self.decode_errors += 1
            return []
        seq = s["Seq"]
        last = self._last_seq
        step = 1
        if last is not None:
            step = (seq - last) & 0xFFFF
            if step == 0 or step >= 0x8000:
                self.bad_sequence += 1
                self._check_watchdogs(now_s)
                return []
        self._last_seq = seq
        self._ticks += step
        if received_s is not None and now_s - received_s > 1.0 / self.cfg.control_rate_hz:
            self.late_cycles += 1
        self._check_watchdogs(now_s)  # a gap longer than the encoder timeout faults before this frame is used
        self._last_encoder_s = now_s
        m = self.cfg.lockstep_period_ticks
        if m and self._valid_setpoints <= (self._ticks - 1) // m:
            # lockstep: this tick's setpoint has not arrived yet (two senders' frames may reach us in
            # either order on a multi-CPU host): answer when it does, so the run stays deterministic
            self._held = (s, seq, step, now_s)
            return []
        return self._control(s, seq, step)

    def _control(self, s: dict[str, Any], seq: int, step: int) -> Out:
        c = self.cfg
        theta = theta_delta_from_counts(s["MotorCounts"], s["JointCounts"], c.counts_per_rev)
        sp = self._tau_d
        tau_d, tau_d_dot, tau_d_ddot = sp if sp is not None else (0.0, 0.0, 0.0)
        # between setpoints, with feedforward, tau_d follows its Taylor expansion from the setpoint's
        # time: s = ticks since it arrived, at most one setpoint period (realtime: the last interval seen)
        age = min(self._ticks - 1 - self._sp_tick, c.lockstep_period_ticks or self._sp_interval)
        res, tau_m = self.law.step(theta, step, tau_d, tau_d_dot, tau_d_ddot, age)
        enabled = self.state == ENABLED
        if sp is None or not enabled:  # no setpoint of this session since enabling: hold zero torque
            tau_m, active, saturated = 0.0, False, False
        else:
            active, saturated = res.active, res.saturated
        self.law.applied(tau_m)
        out = [frames.motor_command(self.codec, tau_m, seq, self._cmd_counter.next(),
                                    active=active, saturated=saturated,
                                    enabled=enabled, node_id=self.node_id)]
        self._telemetry_count += 1
        if self._telemetry_count >= c.telemetry_decimation:
            self._telemetry_count = 0
            tau_s, v = self.law.telemetry(theta, res.V)
            out.append(frames.driver_telemetry(self.codec, tau_s, tau_m, v, node_id=self.node_id))
        return out

    def _on_setpoint(self, data: bytes, now_s: float, received_s: float | None) -> Out:
        if self.session == 0:  # no session: nothing to check a setpoint against
            self.control_rejected += 1
            return []
        if self.rx["TorqueSetpoint"].check(data, now_s, received_s) is not Verdict.OK:
            return []
        s = self.codec.decode(self._ids["TorqueSetpoint"], data).signals
        if abs(s["TauD"]) > self.cfg.tau_max:
            # An intact frame asking for a spring torque the motor cannot hold (|tau_d| > tau_max):
            # counted, never used, and it does not feed the watchdog (SETPOINT_INVALID if only these come).
            self.invalid_setpoints += 1
            self._last_invalid_setpoint_s = now_s
            return []
        self._tau_d = (s["TauD"], s["TauDDot"], float(s["TauDDdot"]))
        self._last_setpoint_s = now_s
        self._valid_setpoints += 1
        held = self._held
        release = held is not None and self._valid_setpoints > (self._ticks - 1) // max(1, self.cfg.lockstep_period_ticks)
        tick = self._ticks - 1 if release else self._ticks  # the first tick that uses this setpoint
        self._sp_interval = max(0, tick - self._sp_tick) if self._valid_setpoints > 1 else 0
        self._sp_tick = tick
        if release:
            self._held = None
            return self._control(held[0], held[1], held[2])
        return []

    def _on_control(self, data: bytes, now_s: float, received_s: float | None) -> Out:
        if len(data) != 8:
            self.control_rejected += 1
            return []
        try:
            f = frames.parse_driver_control(self.codec, data)
        except ProtocolError:  # a Command outside the value table (or a corrupt frame)
            self.decode_errors += 1
            return []
        opening = f.command == "OPEN_SESSION"
        if (not self.codec.check_e2e("DriverControl", data, self.node_id, 0 if opening else f.session)
                or f.target_node != self.node_id):
            self.control_rejected += 1
            return []
        cmd = f.command
        if opening:
            return self._open_session(f.session, now_s)
        if cmd in ("ESTOP", "DISABLE"):
            # less energy: honoured whenever genuine for this node, in this session or in none
            if f.session not in (0, self.session):
                self.control_rejected += 1
                return []
            if f.session:
                self._ctl_seq = max(self._ctl_seq, f.seq)
            if cmd == "ESTOP":
                self.fault(now_s, "ESTOP")
            elif self.state == ENABLED:
                self.state = DISABLED
                self._tau_d = None
                self._event(now_s, "disabled")
            return self._heartbeat(now_s)
        if self.session == 0 or f.session != self.session or f.seq <= self._ctl_seq:
            # another session's frame, or one this session already sent (a replay): never raises energy
            self.control_rejected += 1
            self._event(now_s, "control_refused", command=cmd, session=f.session, seq=f.seq)
            return []
        self._ctl_seq = f.seq
        if cmd == "ENABLE":
            if self.state == DISABLED:
                self.state = ENABLED
                if not self._setpoint_fresh(now_s):
                    self._tau_d = None  # zero torque until a setpoint arrives; the watchdog starts now
                    self._last_setpoint_s = now_s
                self._last_encoder_s = self._last_encoder_s if self._encoder_fresh(now_s) else now_s
                self._event(now_s, "enabled")
            else:
                self._event(now_s, "enable_refused", state=self.state, fault=self.fault_code)
        elif cmd == "CLEAR_FAULT" and self.state == FAULT:
            cause = {"SETPOINT_TIMEOUT": not self._setpoint_fresh(now_s),
                     "SETPOINT_INVALID": not self._setpoint_fresh(now_s),
                     "ENCODER_TIMEOUT": not self._encoder_fresh(now_s)}.get(self.fault_code, False)
            if cause:
                self._event(now_s, "clear_refused", fault=self.fault_code)
            else:
                self._event(now_s, "fault_cleared", fault=self.fault_code)
                self.state, self.fault_code = DISABLED, "NONE"
        return self._heartbeat(now_s)

    def _open_session(self, request_tag: int, now_s: float) -> Out:
        """A new session (not while ENABLED): new CRC context, sequences from the start, no setpoint."""
        if self.state == ENABLED:
            self.control_rejected += 1
            self._event(now_s, "session_refused", state=self.state)
            return self._heartbeat(now_s)
        s = self.session = self._next_session
        self._next_session = _valid_session(s + 1)
        self._ctl_seq, self._param_seq = 0, -1
        self.rx["TorqueSetpoint"].reset(s)
        self.rx["EncoderFeedback"].reset()  # the plant may have restarted meanwhile
        self._last_seq = None
        self._ticks = self._valid_setpoints = self._sp_tick = self._sp_interval = 0
        self._held = None
        self._tau_d = None
        self._last_setpoint_s = self._last_invalid_setpoint_s = None
        self._event(now_s, "session_opened", session=s, request_tag=request_tag)
        return [frames.session_grant(self.codec, s, request_tag, self._grant_counter.next(), node_id=self.node_id),
                *self._heartbeat(now_s)]

    def _on_param(self, data: bytes, now_s: float, received_s: float | None) -> Out:
        if len(data) != 8:
            self.param_rejected += 1
            return []
        try:
            f = frames.parse_param_set(self.codec, data)
        except ProtocolError:
            self.decode_errors += 1
            return []
        name, value = f.param_name, f.value
        genuine = (self.session != 0 and f.seq > self._param_seq
                   and self.codec.check_e2e("ParamSet", data, self.node_id, self.session))
        if not genuine:
            self.param_rejected += 1
            result = "BAD_FRAME"
        else:
            self._param_seq = f.seq
            if name is None or name not in PARAMS:
                result = "UNKNOWN_PARAM"
            elif self.state != DISABLED:
                result = "NOT_DISABLED"
            else:
                typed = check_param(name, value)
                result = "OUT_OF_RANGE" if typed is None else self._apply(name, typed)
        if result in ("UNKNOWN_PARAM", "BAD_FRAME") or name not in PARAMS:
            echo = value if math.isfinite(value) else 0.0  # the request's value, as the DBC says
        else:
            echo = param_value(self.cfg, name)
        if result != "OK":
            self._event(now_s, "param_refused", param=name or f.param_id, value=value, result=result)
        return [frames.param_ack(self.codec, f.param_id, result, echo, self._ack_counter.next(),
                                 node_id=self.node_id, session=self.session)]

    def _apply(self, name: str, typed: Any) -> str:
        old = self.cfg
        self.cfg = with_param(old, name, typed)
        try:
            self._build()
        except ConfigError:  # e.g. a Q that is not positive definite with the other entries
            self.cfg = old
            self._build()
            return "OUT_OF_RANGE"
        return "OK"

    # ---------------------------------------------------------------- periodic
    def _heartbeat(self, now_s: float) -> Out:
        self._last_hb_s = now_s
        return [frames.heartbeat(self.codec, self.node_id, self.state, self.fault_code, self._hb_counter.next(),
                                 rejected_frames=self.rejected_frames, late_cycles=self.late_cycles)]

    def shutdown(self, now_s: float) -> Out:
        """The process is stopping: leave ENABLED (a FAULT stays latched) and say so in a heartbeat."""
        if self.state == ENABLED:
            self.state = DISABLED
            self._tau_d = None
            self._event(now_s, "disabled", reason="shutdown")
        return self._heartbeat(now_s)

    def poll(self, now_s: float) -> Out:
        """Run the time-based watchdogs and send the heartbeat when it is due."""
        self._check_watchdogs(now_s)
        if now_s - self._last_hb_s >= self.cfg.heartbeat_period_s:
            return self._heartbeat(now_s)
        return []

