"""E2E checks: the CRC equals cantools' profile-2 CRC over the frame and its 4-byte context, bit
flips are detected, the context binds node, session and freshness, and receivers never move on a
refused frame."""

from __future__ import annotations

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ProtocolError
from bench.protocol import (AliveCounter, Codec, E2EReceiver, FrameCounter, Verdict, crc_delta, e2e_context,
                            e2e_crc, frames, profile2_crc)
from bench.protocol.e2e import RESYNC_WINDOW, profile2_crc_reference

CODEC = Codec.load()
PROTECTED = [n for n, s in CODEC.messages.items() if s.protected]
PLAIN = [n for n in PROTECTED if not CODEC.messages[n].e2e_extended]
S = 0x3A07  # a session


@settings(max_examples=2000, deadline=None)
@given(payload=st.binary(min_size=2, max_size=16), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools(payload, data_id):
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
    assert profile2_crc_reference(payload, data_id) == compute_profile2_crc(payload, data_id)


@settings(max_examples=1000, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8), ctx=st.binary(min_size=4, max_size=4))
def test_context_crc_is_cantools_profile2_over_frame_and_context(payload, ctx):
    assert e2e_crc(payload, ctx) == compute_profile2_crc(payload + ctx[:3], ctx[3])


def test_crc8_autosar_check_value():
    # CRC-8/AUTOSAR catalogue check value over "123456789" is 0xDF
    assert profile2_crc(b"\x0012345678", ord("9")) == 0xDF
    assert e2e_crc(b"\x0012345", b"6789") == 0xDF


def test_only_the_freshness_streams_are_extended():
    assert [n for n in PROTECTED if CODEC.messages[n].e2e_extended] == ["TorqueSetpoint"]
    assert sorted(n for n in PROTECTED if CODEC.messages[n].e2e_session) == [
        "DriverControl", "ParamAck", "ParamSet", "TorqueSetpoint"]


@pytest.mark.parametrize("name", PLAIN)
@settings(max_examples=30, deadline=None)
@given(payload=st.binary(min_size=7, max_size=7), counter=st.integers(0, 15))
def test_every_single_bit_flip_is_detected(name, payload, counter):
    spec = CODEC.messages[name]
    body = bytearray(b"\x00" + payload)
    body[1] = (body[1] & 0xF0) | counter
    ctx = e2e_context(spec.e2e_data_id, 1, S if spec.e2e_session else 0)
    body[0] = compute_profile2_crc(bytes(body) + ctx[:3], ctx[3])  # the reference implementation
    data = bytes(body)
    assert CODEC.check_e2e(name, data, 1, S)
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert not CODEC.check_e2e(name, bytes(flipped), 1, S), (name, bit)


@pytest.mark.parametrize("name", PLAIN)
def test_context_binds_node_and_session(name):
    """A genuine frame is refused for any other node, and (session-bound messages) in any other session."""
    spec = CODEC.messages[name]
    sigs = {sg.name: (min(sg.choices) if sg.choices else 0) for sg in spec.signals
            if sg.name not in ("CRC", "AliveCounter")}
    if "TargetNode" in sigs:
        sigs["TargetNode"] = 1
    if name == "SessionGrant":
        sigs["Session"] = 1
    _, data = CODEC.encode(name, sigs, 1, 3, session=S)
    assert CODEC.check_e2e(name, data, 1, S)
    assert not any(CODEC.check_e2e(name, data, n, S) for n in range(16) if n != 1)
    others = [CODEC.check_e2e(name, data, 1, s) for s in range(256) if s != S & 0xFF]
    assert not any(others) if spec.e2e_session else all(others)


def test_check_e2e_refuses_extended_streams_and_unprotected():
    with pytest.raises(ProtocolError, match="frame count"):
        CODEC.check_e2e("TorqueSetpoint", bytes(8))
    with pytest.raises(ProtocolError, match="DriverTelemetry.*not E2E protected"):
        CODEC.check_e2e("DriverTelemetry", bytes(8))
    _, b = frames.encoder_feedback(CODEC, 0, 0, 0, 0)
    assert CODEC.check_e2e("EncoderFeedback", b) and not CODEC.check_e2e("EncoderFeedback", b[:7])
    assert not CODEC.check_e2e("MotorCommand", b)  # other data id


def test_counters():
    c = AliveCounter()
    assert [c.next() for _ in range(18)] == list(range(16)) + [0, 1]
    assert AliveCounter(15).next() == 15
    with pytest.raises(ProtocolError):
        AliveCounter(16)
    f = FrameCounter()
    assert [f.next() for _ in range(20)] == list(range(20))
    f.reset()
    assert f.peek == 0


def _sp(fv: int, tau: float = 1.0, session: int = S) -> bytes:
    return frames.torque_setpoint(CODEC, tau, 0.0, 0.0, fv, session=session)[1]


def _enc(counter: int, seq: int = 0) -> bytes:
    return frames.encoder_feedback(CODEC, seq, 0, 0, counter)[1]


# ------------------------------------------------------------------ plain receivers (4-bit counter)
def test_plain_receiver_sequence_with_wrap_and_resync_on_consecutive_frames():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_delta=2)
    seq = [14, 15, 0, 1, 1, 3, 7, 8, 8, 10]
    verdicts = [rx.check(_enc(c), now_s=0.0) for c in seq]
    assert verdicts == [Verdict.OK, Verdict.OK, Verdict.OK, Verdict.OK,  # 15 -> 0 wraps
                        Verdict.REPEATED,  # 1 again
                        Verdict.OK,  # 1 -> 3: one frame lost, within max_delta 2
                        Verdict.WRONG_SEQUENCE,  # 3 -> 7: a jump of 4, only a candidate
                        Verdict.OK,  # 8 follows the candidate: resynchronised
                        Verdict.REPEATED, Verdict.OK]
    assert rx.counts[Verdict.OK] == 7 and rx.rejected == 3


def test_plain_receiver_a_stray_frame_never_moves_the_reference():
    """The ESTOP hole: one stray in-CRC frame (counter 8) must not make the next genuine frame (1) 'out of sequence'."""
    rx = CODEC.e2e_receiver("EncoderFeedback", max_delta=2)
    assert rx.check(_enc(0), 0.0) is Verdict.OK
    assert rx.check(_enc(8), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_enc(1), 0.0) is Verdict.OK
    assert rx.last_counter == 1


def test_plain_receiver_crc_error_leaves_state_untouched_and_stale_frames_keep_the_sequence():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_age_s=0.001)
    assert rx.check(_enc(4), 0.0) is Verdict.OK
    bad = bytearray(_enc(5))
    bad[3] ^= 0x10
    assert rx.check(bytes(bad), 0.0) is Verdict.CRC_ERROR
    assert rx.check(_enc(5)[:7], 0.0) is Verdict.CRC_ERROR  # wrong length
    assert rx.last_counter == 4
    # a receiver descheduled for a while: four genuine frames too old to use, then fresh ones again
    assert [rx.check(_enc(c), now_s=10.0, received_s=9.99) for c in (5, 6, 7, 8)] == [Verdict.STALE] * 4
    assert rx.last_counter == 8  # stale frames are the genuine stream: the next fresh one is in sequence
    assert rx.check(_enc(9), now_s=10.0, received_s=10.0) is Verdict.OK
    assert rx.check(_enc(10), now_s=10.0) is Verdict.OK  # no receive time: not judged stale
    rx.reset()
    assert rx.check(_enc(9), 11.0, 11.0) is Verdict.OK


# ------------------------------------------------------------------ extended receivers (12 freshness bits)
def test_extended_receiver_takes_the_stream_and_counts_losses():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S)
    for fv in range(40):
        assert rx.check(_sp(fv), 0.0) is Verdict.OK
    assert rx.check(_sp(41), 0.0) is Verdict.OK  # one lost
    assert rx.check(_sp(41), 0.0) is Verdict.REPEATED
    assert rx.lost == 1 and rx.last_freshness == 41


@pytest.mark.parametrize("max_delta", [1, 2, 3])
def test_extended_receiver_refuses_every_replay_up_to_4093_frames_old(max_delta):
    """Replay of any earlier frame of the session, at every age 1..4096-max_delta: refused; the receiver
    does not move. (A frame exactly 4097-d frames old has the freshness byte of the frame d ahead.)"""
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=max_delta)
    n = 4200
    sent = [_sp(fv, tau=(fv % 200) / 10.0) for fv in range(n)]
    for data in sent:
        assert rx.check(data, 0.0) is Verdict.OK
    accepted = [age for age in range(1, 4097 - max_delta) if rx.check(sent[n - age], 0.0) is Verdict.OK]
    assert accepted == []
    assert rx.last_freshness == n - 1
    assert rx.check(_sp(n, tau=1.5), 0.0) is Verdict.OK  # positive control: the next genuine frame


def test_extended_receiver_refuses_other_sessions_and_nodes():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S)
    for fv in range(3):
        assert rx.check(_sp(fv), 0.0) is Verdict.OK
    # the next frame count, but from the previous 255 sessions (one context byte differs: always caught)
    assert not any(rx.check(_sp(3, session=S - k), 0.0) is Verdict.OK for k in range(1, 256))
    other_node = frames.torque_setpoint(CODEC, 1.0, 0.0, 0.0, 3, node_id=2, session=S)[1]
    assert rx.check(other_node, 0.0) is not Verdict.OK
    assert rx.check(_sp(3), 0.0) is Verdict.OK


def test_extended_receiver_resynchronises_forward_only():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=2)
    for fv in range(10):
        rx.check(_sp(fv), 0.0)
    assert rx.check(_sp(30), 0.0) is Verdict.WRONG_SEQUENCE  # 20 lost: a candidate only
    assert rx.check(_sp(31), 0.0) is Verdict.OK  # consecutive: resynchronised
    assert rx.last_freshness == 31
    assert rx.check(_sp(31 + RESYNC_WINDOW + 16), 0.0) is Verdict.CRC_ERROR  # beyond the window: unknown
    assert rx.check(_sp(5), 0.0) is not Verdict.OK and rx.check(_sp(6), 0.0) is not Verdict.OK  # backwards: never
    assert rx.last_freshness == 31


def test_stale_extended_frames_keep_the_sequence():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_age_s=0.001)
    assert rx.check(_sp(0), 10.0, 10.0) is Verdict.OK
    assert [rx.check(_sp(fv), 10.0, 9.0) for fv in (1, 2, 3)] == [Verdict.STALE] * 3
    assert rx.last_freshness == 3
    assert rx.check(_sp(4), 10.0, 10.0) is Verdict.OK
    assert rx.check(_sp(2), 10.0, 10.0) is not Verdict.OK  # a replay of a stale one: still refused


def test_crc_delta_keeps_a_changed_frame_valid_in_its_unknown_context():
    data = _sp(1234, tau=2.0)
    new = frames.torque_setpoint(CODEC, -7.5, 3.0, 0.0, 1234, session=S)[1]
    forged = bytes((data[0] ^ crc_delta(data, new),)) + new[1:]
    assert forged == new


def test_receiver_argument_validation():
    with pytest.raises(ProtocolError, match="max_delta"):
        E2EReceiver(1, max_delta=0)
    with pytest.raises(ProtocolError, match="max_delta"):
        E2EReceiver(1, max_delta=16)
    with pytest.raises(ProtocolError, match="data id"):
        E2EReceiver(256)
    with pytest.raises(ProtocolError, match="PlantTruth.*not E2E protected"):
        CODEC.e2e_receiver("PlantTruth")


def test_crc_table_is_the_crc8h2f_polynomial_table():
    """The byte table, built here (the module builds its own at import), is CRC-8/AUTOSAR's: polynomial
    0x2F, register shifted MSB first, computed bit by bit."""
    from bench.protocol.e2e import _build_table

    def entry(i: int) -> int:
        for _ in range(8):
            i = ((i << 1) ^ 0x2F) & 0xFF if i & 0x80 else (i << 1) & 0xFF
        return i

    assert _build_table() == tuple(entry(i) for i in range(256))
