"""AUTOSAR E2E profile 2: CRC equals cantools, bit flips detected, receiver classification."""

from __future__ import annotations

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ProtocolError
from bench.protocol import AliveCounter, Codec, E2EReceiver, Verdict, frames, profile2_crc
from bench.protocol.e2e import profile2_crc_reference

CODEC = Codec.load()
PROTECTED = [n for n, s in CODEC.messages.items() if s.protected]


@settings(max_examples=2000, deadline=None)
@given(payload=st.binary(min_size=2, max_size=16), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools(payload, data_id):
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
    assert profile2_crc_reference(payload, data_id) == compute_profile2_crc(payload, data_id)


def test_crc8_autosar_check_value():
    # CRC-8/AUTOSAR catalogue check value over "123456789" is 0xDF; profile 2 appends the data id, so
    # feed "12345678" after a dummy CRC byte and use data id 0x39 ('9').
    assert profile2_crc(b"\x0012345678", ord("9")) == 0xDF


@pytest.mark.parametrize("name", PROTECTED)
@settings(max_examples=30, deadline=None)
@given(payload=st.binary(min_size=7, max_size=7), counter=st.integers(0, 15))
def test_every_single_bit_flip_is_detected(name, payload, counter):
    spec = CODEC.messages[name]
    # a valid frame with arbitrary (raw) content: set the counter, compute the CRC with cantools
    body = bytearray(b"\x00" + payload)
    body[1] = (body[1] & 0xF0) | counter
    body[0] = compute_profile2_crc(bytes(body), spec.e2e_data_id)
    data = bytes(body)
    assert CODEC.check_e2e(name, data)
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert not CODEC.check_e2e(name, bytes(flipped)), (name, bit)


def test_check_e2e_wrong_length_and_unprotected():
    _, b = frames.torque_setpoint(CODEC, 1.0, 0.0, 0.0, 0)
    assert CODEC.check_e2e("TorqueSetpoint", b)
    assert not CODEC.check_e2e("TorqueSetpoint", b[:7])
    assert not CODEC.check_e2e("EncoderFeedback", b)  # other data id
    with pytest.raises(ProtocolError, match="DriverTelemetry.*not E2E protected"):
        CODEC.check_e2e("DriverTelemetry", bytes(8))


def test_alive_counter_cycles():
    c = AliveCounter()
    assert [c.next() for _ in range(18)] == list(range(16)) + [0, 1]
    assert AliveCounter(15).next() == 15
    with pytest.raises(ProtocolError):
        AliveCounter(16)


def _frame(counter, tau=1.0):
    return frames.torque_setpoint(CODEC, tau, 0.0, 0.0, counter)[1]


def test_receiver_sequence_with_wrap():
    rx = CODEC.e2e_receiver("TorqueSetpoint", max_delta=2)
    seq = [14, 15, 0, 1, 1, 3, 7, 8, 8, 10]
    verdicts = [rx.check(_frame(c), now_s=0.0) for c in seq]
    assert verdicts == [Verdict.OK, Verdict.OK, Verdict.OK, Verdict.OK,  # 15 -> 0 wraps
                        Verdict.REPEATED,  # 1 again
                        Verdict.OK,  # 1 -> 3: one frame lost, within max_delta 2
                        Verdict.WRONG_SEQUENCE,  # 3 -> 7: jump of 4
                        Verdict.OK,  # resynchronised on 7
                        Verdict.REPEATED, Verdict.OK]
    assert rx.lost == 2  # 2 (1 -> 3) and 9 (8 -> 10)
    assert rx.counts[Verdict.OK] == 7 and rx.counts[Verdict.REPEATED] == 2
    assert rx.counts[Verdict.WRONG_SEQUENCE] == 1 and rx.rejected == 3


def test_receiver_wrong_sequence_across_wrap_and_max_delta_1():
    rx = E2EReceiver(CODEC.data_id("TorqueSetpoint"), max_delta=1)
    assert rx.check(_frame(15), 0.0) is Verdict.OK
    assert rx.check(_frame(1), 0.0) is Verdict.WRONG_SEQUENCE  # 15 -> 1 is a jump of 2 (mod 16)
    assert rx.check(_frame(2), 0.0) is Verdict.OK
    assert rx.check(_frame(1), 0.0) is Verdict.WRONG_SEQUENCE  # going back: delta 15


def test_receiver_crc_error_leaves_state_untouched():
    rx = CODEC.e2e_receiver("TorqueSetpoint")
    assert rx.check(_frame(4), 0.0) is Verdict.OK
    bad = bytearray(_frame(5))
    bad[3] ^= 0x10
    assert rx.check(bytes(bad), 0.0) is Verdict.CRC_ERROR
    assert rx.check(_frame(5)[:7], 0.0) is Verdict.CRC_ERROR  # wrong length
    assert rx.check(frames.encoder_feedback(CODEC, 0, 0, 0, 5)[1], 0.0) is Verdict.CRC_ERROR  # other data id
    assert rx.last_counter == 4
    assert rx.check(_frame(5), 0.0) is Verdict.OK
    assert rx.counts[Verdict.CRC_ERROR] == 3


def test_receiver_stale():
    rx = CODEC.e2e_receiver("TorqueSetpoint", max_age_s=0.001)
    assert rx.check(_frame(0), now_s=10.0, received_s=9.9995) is Verdict.OK
    assert rx.check(_frame(1), now_s=10.0, received_s=9.998) is Verdict.STALE
    assert rx.check(_frame(2), now_s=10.0, received_s=10.0) is Verdict.OK  # stale 1 was the reference
    assert rx.check(_frame(3), now_s=10.0) is Verdict.OK  # no receive time: not judged stale
    assert rx.counts[Verdict.STALE] == 1
    rx.reset()
    assert rx.check(_frame(9), 11.0, 11.0) is Verdict.OK


def test_receiver_argument_validation():
    with pytest.raises(ProtocolError, match="max_delta"):
        E2EReceiver(1, max_delta=0)
    with pytest.raises(ProtocolError, match="max_delta"):
        E2EReceiver(1, max_delta=16)
    with pytest.raises(ProtocolError, match="data id"):
        E2EReceiver(256)
    with pytest.raises(ProtocolError, match="PlantTruth.*not E2E protected"):
        CODEC.e2e_receiver("PlantTruth")
