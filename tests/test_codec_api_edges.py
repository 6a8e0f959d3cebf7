"""Codec API at its edges: defaults, the E2E context per message kind, receivers' names, given CRCs,
and errors that name the message, the signal and the reason (the module doc's promise).

(Main properties: tests/test_protocol_codec.py; DBC rules: tests/test_codec_dbc_rules.py.)"""

from __future__ import annotations

import pytest

from bench.errors import ProtocolError
from bench.protocol import Codec, Verdict, frames

CODEC = Codec.load()
S = 0x3A07
SP = {"TauD": 1.0, "TauDDot": 2.0, "TauDDdot": 3.0}
ENC = {"Seq": 7, "MotorCounts": 1000, "JointCounts": 5}
TEL = {"TauS": 0.5, "TauM": -0.5, "V": 2.0}


# ------------------------------------------------------------------ defaults and the E2E context
def test_encode_without_session_is_session_0():
    assert CODEC.encode("TorqueSetpoint", SP, counter=3) == CODEC.encode("TorqueSetpoint", SP, counter=3, session=0)
    assert CODEC.encode("TorqueSetpoint", SP, counter=3) != CODEC.encode("TorqueSetpoint", SP, counter=3, session=1)


def test_plain_messages_ignore_the_freshness_extended_ones_bind_it():
    _, enc = CODEC.encode("EncoderFeedback", ENC, counter=2)
    assert CODEC.compute_crc("EncoderFeedback", enc) == enc[0]
    assert CODEC.compute_crc("EncoderFeedback", enc, freshness=0x350) == enc[0]
    _, sp = CODEC.encode("TorqueSetpoint", SP, counter=0x123, session=S)
    assert CODEC.compute_crc("TorqueSetpoint", sp, 1, S, 0x123) == sp[0]
    assert CODEC.compute_crc("TorqueSetpoint", sp, 1, S, 0x113) != sp[0]  # another freshness block


def test_session_bound_messages_bind_the_session_others_ignore_it():
    _, enc = CODEC.encode("EncoderFeedback", ENC, counter=2, session=0x55)
    assert enc == CODEC.encode("EncoderFeedback", ENC, counter=2)[1]
    assert CODEC.check_e2e("EncoderFeedback", enc, 1, 0x77)


def test_crc_helpers_default_to_node_1_and_no_session():
    _, ctl = CODEC.encode("DriverControl", {"TargetNode": 1, "Command": 0, "Session": 0, "Seq": 0}, counter=0)
    assert CODEC.check_e2e("DriverControl", ctl) and CODEC.compute_crc("DriverControl", ctl) == ctl[0]
    assert CODEC.e2e_receiver("EncoderFeedback").max_delta == 2


def test_compute_crc_refuses_a_wrong_length_naming_it():
    with pytest.raises(ProtocolError, match=r"EncoderFeedback \(0x011\): wrong length 7, expected 8 bytes"):
        CODEC.compute_crc("EncoderFeedback", bytes(7))


def test_receivers_are_named_for_their_message_and_node():
    assert CODEC.e2e_receiver("EncoderFeedback").name == "EncoderFeedback"
    assert CODEC.e2e_receiver("EncoderFeedback", node_id=3).name == "EncoderFeedback node 3"
    with pytest.raises(ProtocolError, match="^EncoderFeedback node 3: max_delta"):
        CODEC.e2e_receiver("EncoderFeedback", node_id=3, max_delta=0)


def test_receiver_defaults_node_1_session_0_and_a_plain_stream_ignores_the_session():
    rx = CODEC.e2e_receiver("TorqueSetpoint")
    assert rx.check(CODEC.encode("TorqueSetpoint", SP, counter=0)[1], 0.0) is Verdict.OK
    other = CODEC.e2e_receiver("TorqueSetpoint", node_id=2)
    assert other.check(CODEC.encode("TorqueSetpoint", SP, counter=0)[1], 0.0) is Verdict.CRC_ERROR
    enc_rx = CODEC.e2e_receiver("EncoderFeedback", session=S)  # not session bound: the session is not used
    assert enc_rx.session == 0
    assert enc_rx.check(CODEC.encode("EncoderFeedback", ENC, counter=0)[1], 0.0) is Verdict.OK


# ------------------------------------------------------------------ AliveCounter / CRC given as signals
def test_alive_counter_as_a_signal_gets_the_crc_computed():
    _, a = CODEC.encode("EncoderFeedback", {**ENC, "AliveCounter": 9})
    assert a == CODEC.encode("EncoderFeedback", ENC, counter=9)[1]


def test_a_given_crc_is_taken_verbatim_within_0_255():
    for crc in (0, 255):
        _, forged = CODEC.encode("EncoderFeedback", {**ENC, "AliveCounter": 9, "CRC": crc})
        assert forged[0] == crc and forged[1:] == CODEC.encode("EncoderFeedback", ENC, counter=9)[1][1:]
    for bad in (256, -1, 1.0):
        with pytest.raises(ProtocolError, match=rf"EncoderFeedback \(0x011\): CRC must be an int in 0..255, got {bad}"):
            CODEC.encode("EncoderFeedback", {**ENC, "AliveCounter": 9, "CRC": bad})


def test_without_counter_a_missing_signal_is_named_not_the_alive_counter():
    with pytest.raises(ProtocolError, match=r"TorqueSetpoint \(0x041\): missing signal\(s\) TauDDdot$"):
        CODEC.encode("TorqueSetpoint", {"AliveCounter": 1, "TauD": 0.0, "TauDDot": 0.0})
    with pytest.raises(ProtocolError, match="AliveCounter are filled from counter=; do not pass them too"):
        CODEC.encode("TorqueSetpoint", {"AliveCounter": 1, "TauD": 0.0, "TauDDot": 0.0}, counter=1)


def test_extended_counter_error_says_a_frame_count_is_allowed():
    with pytest.raises(ProtocolError, match=r"alive counter must be an int in 0..15 \(or a frame count >= 0\), got -1"):
        CODEC.encode("TorqueSetpoint", SP, counter=-1)
    with pytest.raises(ProtocolError, match=r"alive counter must be an int in 0..15, got 16$"):
        CODEC.encode("EncoderFeedback", ENC, counter=16)


# ------------------------------------------------------------------ errors naming what is wrong
def test_unprotected_message_with_an_unknown_signal_names_it():
    with pytest.raises(ProtocolError, match=r"DriverTelemetry \(0x101\): unknown signal\(s\) 'Foo', 'Bar'"):
        CODEC.encode("DriverTelemetry", {**TEL, "Foo": 1, "Bar": 2})


def test_every_missing_and_every_e2e_signal_is_listed():
    with pytest.raises(ProtocolError, match=r"missing signal\(s\) TauDDot, TauDDdot$"):
        CODEC.encode("TorqueSetpoint", {"TauD": 0.0}, counter=0)
    with pytest.raises(ProtocolError, match="CRC, AliveCounter are filled from counter=|AliveCounter, CRC are filled"):
        CODEC.encode("TorqueSetpoint", {**SP, "CRC": 0, "AliveCounter": 1}, counter=1)


def test_signals_that_are_not_a_mapping_are_named():
    with pytest.raises(ProtocolError, match=r"DriverTelemetry \(0x101\): signals must be a mapping, got list"):
        CODEC.encode("DriverTelemetry", [0.5, -0.5, 2.0])


def test_value_errors_name_the_signal_value_unit_and_bound():
    with pytest.raises(ProtocolError, match=r"signal TauS: value 40.0 N m is above the maximum 32.767 N m$"):
        CODEC.encode("DriverTelemetry", {**TEL, "TauS": 40.0})
    with pytest.raises(ProtocolError, match=r"signal Seq: value -1 tick is below the minimum 0 tick$"):
        CODEC.encode("EncoderFeedback", {**ENC, "Seq": -1}, counter=0)
    with pytest.raises(ProtocolError, match=r"signal Command: value 9 is above the maximum 5$"):  # no unit
        CODEC.encode("DriverControl", {"TargetNode": 1, "Command": 9, "Session": 0, "Seq": 0}, counter=0)
    with pytest.raises(ProtocolError, match=r"signal TauS: value must be a number, got list"):
        CODEC.encode("DriverTelemetry", {**TEL, "TauS": [1]})
    with pytest.raises(ProtocolError, match=r"signal Command: 'FLY' is not in the value table "
                                            r"\(NOP, ENABLE, DISABLE, CLEAR_FAULT, ESTOP, OPEN_SESSION\)"):
        CODEC.encode("DriverControl", {"TargetNode": 1, "Command": "FLY", "Session": 0, "Seq": 0}, counter=0)


def test_the_failing_signal_is_named_when_others_sit_exactly_on_their_bounds():
    f32max = 3.4028234663852886e38
    with pytest.raises(ProtocolError, match="signal TauM:"):  # V at the float32 maximum is fine
        CODEC.encode("DriverTelemetry", {"TauS": 0.0, "TauM": 99.0, "V": f32max})
    sg = CODEC.spec("DriverTelemetry").by_name["TauS"]
    tol = abs(sg.scale) * 1e-6
    for edge in (sg.minimum - tol, sg.maximum + tol):  # the tolerance's own edges are accepted
        CODEC.encode("DriverTelemetry", {**TEL, "TauS": edge})
        with pytest.raises(ProtocolError, match="signal TauM:"):
            CODEC.encode("DriverTelemetry", {"TauS": edge, "TauM": 99.0, "V": 0.0})


def test_decode_error_reports_the_raw_value_of_its_field_only():
    fid, b = frames.driver_control(CODEC, "NOP", 0xFFFFFF, session=0xFFFF)  # every bit above Command set
    forged = bytearray(b)
    forged[2] = 9
    with pytest.raises(ProtocolError, match=r"DriverControl \(0x031\): signal Command raw value 9 is outside"):
        CODEC.decode(fid, bytes(forged))


def test_decode_of_something_not_bytes_names_its_type():
    with pytest.raises(ProtocolError, match=r"DriverTelemetry \(0x101\): data must be bytes, got list"):
        CODEC.decode_message("DriverTelemetry", [0] * 8)  # its float32 is read from a buffer


def test_unknown_message_class_error_names_the_class():
    with pytest.raises(ProtocolError, match=r"frame 0x051: unknown ID \(message class 0x5 is not in the DBC\)"):
        CODEC.identify(0x051)


@pytest.mark.parametrize("call", [
    lambda: CODEC.frame_id("Heartbeat", 16),
    lambda: CODEC.encode("Heartbeat", {}, node_id=-1),
])
def test_bad_node_id_names_the_message(call):
    with pytest.raises(ProtocolError, match=r"^Heartbeat: node id must be an int in 0..15, got"):
        call()


def test_value_table_lookups_name_message_signal_and_choices():
    assert CODEC.choice_value("DriverControl", "Command", "ESTOP") == 4
    assert CODEC.choice_label("DriverControl", "Command", 4) == "ESTOP"
    with pytest.raises(ProtocolError, match=r"^DriverControl: 'FLY' is not a value of Command "
                                            r"\(one of NOP, ENABLE, DISABLE, CLEAR_FAULT, ESTOP, OPEN_SESSION\)$"):
        CODEC.choice_value("DriverControl", "Command", "FLY")
    with pytest.raises(ProtocolError, match=r"^DriverControl: 9 is not in the value table of Command$"):
        CODEC.choice_label("DriverControl", "Command", 9)
    with pytest.raises(ProtocolError, match=r"^DriverControl: unknown signal 'Nope'$"):
        CODEC.choices("DriverControl", "Nope")


# ------------------------------------------------------------------ field reader, reference path
def test_field_reader_masks_its_field_from_the_bits_around_it():
    read_seq = CODEC.field_reader("EncoderFeedback", "Seq")
    _, data = CODEC.encode("EncoderFeedback", {"Seq": 0x1234, "MotorCounts": 262143, "JointCounts": 262143}, counter=15)
    assert read_seq(data) == 0x1234


@pytest.mark.parametrize(("msg", "sig"), [("TorqueSetpoint", "TauDDdot"), ("DriverTelemetry", "V"),
                                          ("PlantTruth", "JointAngle")])
def test_field_reader_refuses_signed_float_or_scaled_signals(msg, sig):
    with pytest.raises(ProtocolError, match=f"{msg}.{sig}: field_reader is for unsigned integer signals"):
        CODEC.field_reader(msg, sig)


def test_reference_path_errors_are_protocol_errors_naming_the_message():
    with pytest.raises(ProtocolError, match="unknown message 'Nope'"):
        CODEC.reference_decode("Nope", bytes(8))
    with pytest.raises(ProtocolError, match="unknown message 'Nope'"):
        CODEC.reference_encode("Nope", {})
    with pytest.raises(ProtocolError, match=r"^TorqueSetpoint \(0x041\): "):
        CODEC.reference_decode("TorqueSetpoint", b"\x00")
    with pytest.raises(ProtocolError, match=r"^TorqueSetpoint \(0x041\): "):
        CODEC.reference_encode("TorqueSetpoint", {**SP, "CRC": 0, "AliveCounter": 0, "TauD": 99.0})  # strict
    _, b = CODEC.encode("TorqueSetpoint", SP, counter=0)
    assert CODEC.reference_decode("TorqueSetpoint", b)["TauDDot"] == pytest.approx(2.0)  # scaled
