"""Frame builders/parsers and bus load."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ProtocolError
from bench.protocol import Codec, bus_load, frame_bits, frame_time_s, frames
from bench.protocol.busload import fd_padded_length

CODEC = Codec.load()
tau = st.floats(-32.768, 32.767, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(seq=st.integers(0, 10**7), m=st.integers(0, 2**18 - 1), j=st.integers(0, 2**18 - 1),
       c=st.integers(0, 15), node=st.integers(0, 15))
def test_encoder_feedback_round_trip(seq, m, j, c, node):
    fid, b = frames.encoder_feedback(CODEC, seq, m, j, c, node_id=node)
    name, n, f = frames.parse(CODEC, fid, b)
    assert (name, n) == ("EncoderFeedback", node)
    assert f == frames.EncoderFeedbackFrame(seq % 65536, m, j, c)


@settings(max_examples=200, deadline=None)
@given(t=tau, seq=st.integers(0, 10**6), c=st.integers(0, 15), a=st.booleans(), s=st.booleans(),
       e=st.booleans())
def test_motor_command_round_trip(t, seq, c, a, s, e):
    _, b = frames.motor_command(CODEC, t, seq, c, active=a, saturated=s, enabled=e)
    f = frames.parse_motor_command(CODEC, b)
    assert abs(f.tau_m_nm - t) <= 0.0005 + 1e-12
    assert (f.echo_seq, f.active, f.saturated, f.enabled, f.counter) == (seq % 65536, a, s, e, c)


@settings(max_examples=200, deadline=None)
@given(t=tau, td=st.floats(-1310.72, 1310.71), tdd=st.floats(-131072, 131071), c=st.integers(0, 15))
def test_torque_setpoint_round_trip(t, td, tdd, c):
    f = frames.parse_torque_setpoint(CODEC, frames.torque_setpoint(CODEC, t, td, tdd, c)[1])
    assert abs(f.tau_d_nm - t) <= 0.0005 + 1e-12
    assert abs(f.tau_d_dot_nm_s - td) <= 0.005 + 1e-9
    assert abs(f.tau_d_ddot_nm_s2 - tdd) <= 0.5 and isinstance(f.tau_d_ddot_nm_s2, float)


def test_strict_out_of_range_is_not_clamped():
    with pytest.raises(ProtocolError, match=r"MotorCommand \(0x021\): signal TauM: value 40.0 N m is above"):
        frames.motor_command(CODEC, 40.0, 0, 0)
    with pytest.raises(ProtocolError, match="MotorCounts: value 262144 counts is above"):
        frames.encoder_feedback(CODEC, 0, 2**18, 0, 0)
    with pytest.raises(ProtocolError, match="seq must be a tick index"):
        frames.encoder_feedback(CODEC, -1, 0, 0, 0)
    with pytest.raises(ProtocolError, match="RejectedFrames must be an int >= 0"):
        frames.heartbeat(CODEC, 1, "DISABLED", "NONE", 0, rejected_frames=-1)
    with pytest.raises(ProtocolError, match="JointRate: value 40.0 rad/s is above"):
        frames.plant_truth(CODEC, 0.0, 0.0, 40.0, 0.0)


def test_plant_truth_wraps_angle():
    for q, expect in ((0.5, 0.5), (0.5 + 2 * math.pi, 0.5), (-4.0, -4.0 + 2 * math.pi), (math.pi, -math.pi)):
        f = frames.parse_plant_truth(CODEC, frames.plant_truth(CODEC, 0.0, q, 0.0, 0.0)[1])
        assert f.joint_angle_rad == pytest.approx(expect, abs=5e-5)
    with pytest.raises(ProtocolError, match="JointAngle.*not finite"):
        frames.plant_truth(CODEC, 0.0, math.nan, 0.0, 0.0)


def test_enum_fields_and_labels():
    for cmd in ("NOP", "ENABLE", "DISABLE", "CLEAR_FAULT", "ESTOP", "OPEN_SESSION"):
        assert frames.parse_driver_control(CODEC, frames.driver_control(CODEC, cmd, 0)[1]).command == cmd
    assert CODEC.choice_value("DriverControl", "Command", "ESTOP") == 4
    assert CODEC.choices("ParamAck", "Result") == {0: "OK", 1: "OUT_OF_RANGE", 2: "NOT_DISABLED",
                                                   3: "UNKNOWN_PARAM", 4: "BAD_FRAME"}
    hb = frames.parse_heartbeat(CODEC, frames.heartbeat(CODEC, 1, "FAULT", "ENCODER_TIMEOUT", 3)[1])
    assert (hb.state, hb.fault_code, hb.protocol_version) == ("FAULT", "ENCODER_TIMEOUT", CODEC.protocol_version)
    with pytest.raises(ProtocolError, match="unknown ID"):
        frames.parse(CODEC, 0x7F1, bytes(8))


# ------------------------------------------------------------------ bus load (hand computed)
def test_classic_frame_bits():
    # standard: 47 + 8n without stuffing; worst case 34 + 8n + 13 + floor((33 + 8n) / 4)
    assert frame_bits(8, stuffing=False).total == 111
    assert frame_bits(8).total == 135  # 64 + 47 + floor(97/4) = 24
    assert frame_bits(0).total == 55  # 47 + floor(33/4) = 8
    assert frame_bits(1).total == 65  # 55 + 8 + floor(41/4) - 8 = 63 + 2
    # extended: 67 + 8n; worst case 54 + 8n + 13 + floor((53 + 8n) / 4)
    assert frame_bits(8, extended=True, stuffing=False).total == 131
    assert frame_bits(8, extended=True).total == 160  # 131 + floor(117/4) = 29
    with pytest.raises(ProtocolError, match="exceeds 8"):
        frame_bits(9)


def test_fd_frame_bits():
    # standard FD, 8 bytes: nominal 17 + 13 = 30; data 1 + 4 + 64 + 4 + 17 + 6 = 96
    assert frame_bits(8, fd=True, stuffing=False) == (30, 96)
    # stuffing over 17 + 1 + 4 + 64 = 86 bits: floor(85/4) = 21, of which floor(16/4) = 4 nominal
    assert frame_bits(8, fd=True) == (34, 113)
    # 64 bytes: CRC-21 and 7 fixed stuff bits: 1 + 4 + 512 + 4 + 21 + 7 = 549
    assert frame_bits(64, fd=True, stuffing=False) == (30, 549)
    assert frame_bits(9, fd=True, stuffing=False) == frame_bits(12, fd=True, stuffing=False)
    assert frame_bits(8, fd=True, brs=False, stuffing=False) == (126, 0)
    assert fd_padded_length(17) == 20
    with pytest.raises(ProtocolError):
        fd_padded_length(65)


def test_bus_load():
    # 5000 standard 8-byte frames/s at 1 Mbit/s: 5000 * 135 us = 0.675 (worst case), 0.555 unstuffed
    assert bus_load({8: 5000}, 1_000_000) == pytest.approx(0.675)
    assert bus_load({8: 5000}, 1_000_000, stuffing=False) == pytest.approx(0.555)
    # CAN FD 1/5 Mbit/s: 34 us + 113 / 5 us = 56.6 us per frame
    assert frame_time_s(8, 1e6, 5e6, fd=True) == pytest.approx(56.6e-6)
    assert bus_load({8: 10_000}, 1e6, fd=True, data_bitrate=5e6) == pytest.approx(0.566)
    assert bus_load({8: 1000, 0: 1000}, 500_000) == pytest.approx(1000 * (135 + 55) / 500_000)
