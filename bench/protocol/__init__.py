"""Protocol layer: the DBC-driven codec, frame builders/parsers, AUTOSAR E2E checks, bus load.

Pure (bytes in/out); never imports ``can``.
"""

from bench.protocol.busload import FrameBits, bus_load, fd_padded_length, frame_bits, frame_time_s
from bench.protocol.codec import Codec, Decoded, MessageSpec, SignalSpec, default_dbc_path
from bench.protocol.e2e import (
    COUNTER_MODULO,
    AliveCounter,
    E2EReceiver,
    FrameCounter,
    Verdict,
    crc_delta,
    e2e_context,
    e2e_crc,
    profile2_crc,
    profile2_crc_reference,
)
from bench.protocol.layout import NODE_BITS, make_id, split_id, with_node
from bench.protocol.frames import (
    DriverControlFrame,
    DriverTelemetryFrame,
    EncoderFeedbackFrame,
    HeartbeatFrame,
    MotorCommandFrame,
    ParamAckFrame,
    ParamSetFrame,
    PlantTruthFrame,
    SessionGrantFrame,
    TorqueSetpointFrame,
    driver_control,
    driver_telemetry,
    encoder_feedback,
    heartbeat,
    motor_command,
    param_ack,
    param_set,
    parse,
    parse_driver_control,
    parse_driver_telemetry,
    parse_encoder_feedback,
    parse_heartbeat,
    parse_motor_command,
    parse_param_ack,
    parse_param_set,
    parse_plant_truth,
    parse_session_grant,
    parse_torque_setpoint,
    plant_truth,
    session_grant,
    torque_setpoint,
)

__all__ = [
    "COUNTER_MODULO", "AliveCounter", "FrameCounter", "SessionGrantFrame", "crc_delta", "e2e_context",
    "e2e_crc", "parse_session_grant", "session_grant", "Codec", "Decoded", "DriverControlFrame",
    "DriverTelemetryFrame", "E2EReceiver", "EncoderFeedbackFrame", "FrameBits", "HeartbeatFrame",
    "MessageSpec", "MotorCommandFrame", "ParamAckFrame", "ParamSetFrame", "PlantTruthFrame",
    "SignalSpec", "TorqueSetpointFrame", "Verdict", "bus_load", "default_dbc_path",
    "driver_control", "driver_telemetry", "encoder_feedback", "fd_padded_length", "frame_bits",
    "frame_time_s", "heartbeat", "motor_command", "param_ack", "param_set", "parse",
    "parse_driver_control", "parse_driver_telemetry", "parse_encoder_feedback", "parse_heartbeat",
    "parse_motor_command", "parse_param_ack", "parse_param_set", "parse_plant_truth",
    "parse_torque_setpoint", "plant_truth", "profile2_crc", "profile2_crc_reference",
    "torque_setpoint", "NODE_BITS", "make_id", "split_id", "with_node",
]
