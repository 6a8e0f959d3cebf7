"""Pure builders and parsers of every bench frame, in SI units.

Builders return ``(arbitration_id, bytes)``; parsers take the payload (``parse_*(codec, data)``) and
return small frozen dataclasses; ``parse(codec, arbitration_id, data)`` dispatches on the ID.
Strict: an out-of-range value raises ``ProtocolError`` (the caller decides how to saturate). Three
things are not clamping but the documented field semantics: ``seq``/``echo_seq`` are tick indices
sent modulo 2^16; the heartbeat's counters saturate at the field maximum; the joint angle of
PlantTruth is an angle and is wrapped to [-pi, pi).

Value-table fields take the label (``"ENABLE"``) or the raw int and parse to the label; a raw value
missing from the table raises (ParamId excepted: an unknown parameter must still be answered with
UNKNOWN_PARAM, so ``ParamSetFrame.param_id`` is the int and ``param_name`` is ``None``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bench.errors import ProtocolError
from bench.protocol.codec import Codec

__all__ = [
    "DriverControlFrame", "DriverTelemetryFrame", "EncoderFeedbackFrame", "HeartbeatFrame",
    "MotorCommandFrame", "ParamAckFrame", "ParamSetFrame", "PlantTruthFrame", "TorqueSetpointFrame",
    "driver_control", "driver_telemetry", "encoder_feedback", "heartbeat", "motor_command",
    "param_ack", "param_set", "parse", "parse_driver_control", "parse_driver_telemetry",
    "parse_encoder_feedback", "parse_heartbeat", "parse_motor_command", "parse_param_ack",
    "parse_param_set", "parse_plant_truth", "parse_session_grant", "parse_torque_setpoint", "plant_truth",
    "session_grant", "SessionGrantFrame", "torque_setpoint",
]

_SEQ_MOD = 1 << 16
_TWO_PI = 2.0 * math.pi


def _tick(name: str, field: str, n: Any) -> int:
    if n.__class__ is not int or n < 0:
        raise ProtocolError(f"{name}: {field} must be a tick index (int >= 0), got {n!r}")
    return n % _SEQ_MOD


def _saturating(codec: Codec, name: str, signal: str, n: Any) -> int:
    if n.__class__ is not int or n < 0:
        raise ProtocolError(f"{name}: {signal} must be an int >= 0, got {n!r}")
    hi = codec.spec(name).by_name[signal].maximum
    return n if n <= hi else int(hi)


def _label(codec: Codec, name: str, signal: str, raw: int) -> str:
    return codec.choice_label(name, signal, raw)


def _wrap_angle(q: float) -> float:
    if not math.isfinite(q):
        return q  # the codec refuses it with a clear message
    w = (q + math.pi) % _TWO_PI - math.pi
    return w if w < math.pi else -math.pi


# ---------------------------------------------------------------- frame dataclasses
@dataclass(frozen=True, slots=True)
class EncoderFeedbackFrame:
    seq: int  # tick index modulo 2^16
    motor_counts: int
    joint_counts: int
    counter: int


@dataclass(frozen=True, slots=True)
class MotorCommandFrame:
    tau_m_nm: float
    echo_seq: int
    active: bool
    saturated: bool
    enabled: bool
    counter: int


@dataclass(frozen=True, slots=True)
class TorqueSetpointFrame:
    tau_d_nm: float
    tau_d_dot_nm_s: float
    tau_d_ddot_nm_s2: float
    counter: int


@dataclass(frozen=True, slots=True)
class DriverControlFrame:
    command: str  # NOP, ENABLE, DISABLE, CLEAR_FAULT, ESTOP, OPEN_SESSION
    target_node: int
    counter: int
    session: int  # the session it belongs to (OPEN_SESSION: the request tag)
    seq: int  # the sender's DriverControl sequence number in the session


@dataclass(frozen=True, slots=True)
class SessionGrantFrame:
    session: int
    request_tag: int
    counter: int


@dataclass(frozen=True, slots=True)
class ParamSetFrame:
    param_id: int
    param_name: str | None  # None: not in the DBC's value table (answer UNKNOWN_PARAM)
    value: float
    counter: int
    seq: int  # the sender's ParamSet sequence number in the session, 0..4095 (SeqHigh << 4 | counter)


@dataclass(frozen=True, slots=True)
class ParamAckFrame:
    param_id: int
    param_name: str | None
    result: str  # OK, OUT_OF_RANGE, NOT_DISABLED, UNKNOWN_PARAM, BAD_FRAME
    value: float
    counter: int


@dataclass(frozen=True, slots=True)
class HeartbeatFrame:
    state: str
    fault_code: str
    protocol_version: int
    rejected_frames: int
    late_cycles: int
    counter: int


@dataclass(frozen=True, slots=True)
class DriverTelemetryFrame:
    tau_s_nm: float
    tau_m_nm: float
    v: float


@dataclass(frozen=True, slots=True)
class PlantTruthFrame:
    tau_s_true_nm: float
    joint_angle_rad: float
    joint_rate_rad_s: float
    tau_ext_nm: float


# ---------------------------------------------------------------- builders
def encoder_feedback(codec: Codec, seq: int, motor_counts: int, joint_counts: int, counter: int,
                     node_id: int | None = None) -> tuple[int, bytes]:
    return codec.encode("EncoderFeedback", {
        "Seq": _tick("EncoderFeedback", "seq", seq), "MotorCounts": motor_counts,
        "JointCounts": joint_counts}, node_id, counter)


def motor_command(codec: Codec, tau_m_nm: float, echo_seq: int, counter: int, *, active: bool = False,
                  saturated: bool = False, enabled: bool = True,
                  node_id: int | None = None) -> tuple[int, bytes]:
    return codec.encode("MotorCommand", {
        "TauM": tau_m_nm, "EchoSeq": _tick("MotorCommand", "echo_seq", echo_seq),
        "Active": bool(active), "Saturated": bool(saturated), "Enabled": bool(enabled)},
        node_id, counter)


def torque_setpoint(codec: Codec, tau_d_nm: float, tau_d_dot_nm_s: float, tau_d_ddot_nm_s2: float,
                    counter: int, node_id: int | None = None, session: int = 0) -> tuple[int, bytes]:
    """Setpoint number ``counter`` of ``session`` (its frame count: low 4 bits on the wire, bits 4..11 in the CRC)."""
    return codec.encode("TorqueSetpoint", {
        "TauD": tau_d_nm, "TauDDot": tau_d_dot_nm_s, "TauDDdot": tau_d_ddot_nm_s2}, node_id, counter, session)


_SEQ24 = (1 << 24) - 1


def driver_control(codec: Codec, command: str | int, seq: int, node_id: int | None = None,
                   session: int = 0) -> tuple[int, bytes]:
    """State machine command number ``seq`` of ``session`` for driver ``node_id``; TargetNode repeats
    the node id in the payload. OPEN_SESSION: ``session`` is the request tag and the CRC context
    carries no session (the driver has not granted one yet)."""
    if seq.__class__ is not int or not 0 <= seq <= _SEQ24:
        raise ProtocolError(f"DriverControl: seq must be an int in 0..{_SEQ24}, got {seq!r}")
    target = codec.spec("DriverControl").frame_id & 0xF if node_id is None else node_id
    opening = command == "OPEN_SESSION" or command == codec.choice_value("DriverControl", "Command", "OPEN_SESSION")
    return codec.encode("DriverControl", {"TargetNode": target, "Command": command, "Session": session,
                                          "Seq": seq}, node_id, seq & 0x0F, 0 if opening else session)


def session_grant(codec: Codec, session: int, request_tag: int, counter: int,
                  node_id: int | None = None) -> tuple[int, bytes]:
    """The driver's answer to OPEN_SESSION: the new ``session`` for the request ``request_tag``."""
    return codec.encode("SessionGrant", {"Session": session, "RequestTag": request_tag}, node_id, counter)


def param_set(codec: Codec, param: str | int, value: float, seq: int, node_id: int | None = None,
              session: int = 0) -> tuple[int, bytes]:
    """ParamSet number ``seq`` (0..4095) of ``session``."""
    if seq.__class__ is not int or not 0 <= seq <= 0xFFF:
        raise ProtocolError(f"ParamSet: seq must be an int in 0..4095, got {seq!r}")
    return codec.encode("ParamSet", {"ParamId": param, "Value": value, "SeqHigh": seq >> 4},
                        node_id, seq & 0x0F, session)


def param_ack(codec: Codec, param: str | int, result: str | int, value: float, counter: int,
              node_id: int | None = None, session: int = 0) -> tuple[int, bytes]:
    return codec.encode("ParamAck", {"ParamId": param, "Result": result, "Value": value},
                        node_id, counter, session)


def heartbeat(codec: Codec, node_id: int, state: str | int, fault_code: str | int, counter: int, *,
              rejected_frames: int = 0, late_cycles: int = 0,
              protocol_version: int | None = None) -> tuple[int, bytes]:
    """Heartbeat of node ``node_id`` (the sender: ``codec.node_ids['PLANT']`` etc.)."""
    n = "Heartbeat"
    return codec.encode(n, {
        "State": state, "FaultCode": fault_code,
        "ProtocolVersion": codec.protocol_version if protocol_version is None else protocol_version,
        "RejectedFrames": _saturating(codec, n, "RejectedFrames", rejected_frames),
        "LateCycles": _saturating(codec, n, "LateCycles", late_cycles)}, node_id, counter)


def driver_telemetry(codec: Codec, tau_s_nm: float, tau_m_nm: float, v: float,
                     node_id: int | None = None) -> tuple[int, bytes]:
    return codec.encode("DriverTelemetry", {"TauS": tau_s_nm, "TauM": tau_m_nm, "V": v}, node_id)


def plant_truth(codec: Codec, tau_s_true_nm: float, joint_angle_rad: float, joint_rate_rad_s: float,
                tau_ext_nm: float, node_id: int | None = None) -> tuple[int, bytes]:
    return codec.encode("PlantTruth", {
        "TauSTrue": tau_s_true_nm, "JointAngle": _wrap_angle(joint_angle_rad),
        "JointRate": joint_rate_rad_s, "TauExt": tau_ext_nm}, node_id)


# ---------------------------------------------------------------- parsers (payload only)
def parse_encoder_feedback(codec: Codec, data: bytes) -> EncoderFeedbackFrame:
    s = codec.decode_message("EncoderFeedback", data)
    return EncoderFeedbackFrame(s["Seq"], s["MotorCounts"], s["JointCounts"], s["AliveCounter"])


def parse_motor_command(codec: Codec, data: bytes) -> MotorCommandFrame:
    s = codec.decode_message("MotorCommand", data)
    return MotorCommandFrame(s["TauM"], s["EchoSeq"], bool(s["Active"]), bool(s["Saturated"]),
                             bool(s["Enabled"]), s["AliveCounter"])


def parse_torque_setpoint(codec: Codec, data: bytes) -> TorqueSetpointFrame:
    s = codec.decode_message("TorqueSetpoint", data)
    return TorqueSetpointFrame(s["TauD"], s["TauDDot"], float(s["TauDDdot"]), s["AliveCounter"])


def parse_driver_control(codec: Codec, data: bytes) -> DriverControlFrame:
    n = "DriverControl"
    s = codec.decode_message(n, data)
    return DriverControlFrame(_label(codec, n, "Command", s["Command"]), s["TargetNode"],
                              s["AliveCounter"], s["Session"], s["Seq"])


def parse_session_grant(codec: Codec, data: bytes) -> SessionGrantFrame:
    s = codec.decode_message("SessionGrant", data)
    return SessionGrantFrame(s["Session"], s["RequestTag"], s["AliveCounter"])


def parse_param_set(codec: Codec, data: bytes) -> ParamSetFrame:
    n = "ParamSet"
    s = codec.decode_message(n, data)
    pid = s["ParamId"]
    return ParamSetFrame(pid, codec.choices(n, "ParamId").get(pid), s["Value"], s["AliveCounter"],
                         (s["SeqHigh"] << 4) | s["AliveCounter"])


def parse_param_ack(codec: Codec, data: bytes) -> ParamAckFrame:
    n = "ParamAck"
    s = codec.decode_message(n, data)
    pid = s["ParamId"]
    return ParamAckFrame(pid, codec.choices(n, "ParamId").get(pid),
                         _label(codec, n, "Result", s["Result"]), s["Value"], s["AliveCounter"])


def parse_heartbeat(codec: Codec, data: bytes) -> HeartbeatFrame:
    n = "Heartbeat"
    s = codec.decode_message(n, data)
    return HeartbeatFrame(_label(codec, n, "State", s["State"]),
                          _label(codec, n, "FaultCode", s["FaultCode"]), s["ProtocolVersion"],
                          s["RejectedFrames"], s["LateCycles"], s["AliveCounter"])


def parse_driver_telemetry(codec: Codec, data: bytes) -> DriverTelemetryFrame:
    s = codec.decode_message("DriverTelemetry", data)
    return DriverTelemetryFrame(s["TauS"], s["TauM"], s["V"])


def parse_plant_truth(codec: Codec, data: bytes) -> PlantTruthFrame:
    s = codec.decode_message("PlantTruth", data)
    return PlantTruthFrame(s["TauSTrue"], s["JointAngle"], s["JointRate"], s["TauExt"])


_PARSERS = {
    "EncoderFeedback": parse_encoder_feedback, "MotorCommand": parse_motor_command,
    "TorqueSetpoint": parse_torque_setpoint, "DriverControl": parse_driver_control,
    "ParamSet": parse_param_set, "ParamAck": parse_param_ack, "Heartbeat": parse_heartbeat,
    "SessionGrant": parse_session_grant,
    "DriverTelemetry": parse_driver_telemetry, "PlantTruth": parse_plant_truth,
}


def parse(codec: Codec, arbitration_id: int, data: bytes) -> tuple[str, int, Any]:
    """``(message name, node id, frame dataclass)`` of any bench frame (no CRC check)."""
    name, node_id = codec.identify(arbitration_id)
    parser = _PARSERS.get(name)
    if parser is None:
        raise ProtocolError(f"{name} ({arbitration_id:#05x}): no parser for this message")
    return name, node_id, parser(codec, data)
