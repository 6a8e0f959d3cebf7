"""E2E receivers at their edges: defaults, argument bounds, loss accounting, resynchronisation at the
window's and max_delta's edges, staleness at equality and on every path that accepts a frame.

(The main properties: tests/test_protocol_e2e.py. These pin the boundaries mutation testing found
unchecked, docs/mutation.md.)"""

from __future__ import annotations

import math

import pytest

from bench.errors import ProtocolError
from bench.protocol import AliveCounter, Codec, E2EReceiver, Verdict, e2e_context, e2e_crc, frames
from bench.protocol.e2e import RESYNC_WINDOW, profile2_crc_reference

CODEC = Codec.load()
S = 0x3A07
SP_ID = CODEC.messages["TorqueSetpoint"].e2e_data_id
ENC_ID = CODEC.messages["EncoderFeedback"].e2e_data_id


def _sp(fv: int, session: int = S) -> bytes:
    return frames.torque_setpoint(CODEC, 1.0, 0.0, 0.0, fv, session=session)[1]


def _enc(counter: int) -> bytes:
    return frames.encoder_feedback(CODEC, 0, 0, 0, counter)[1]


def _plain_frame(data_id: int, counter: int, node: int = 0, session: int = 0, length: int = 8) -> bytes:
    """A frame protected by hand: counter in byte 1's low nibble, CRC over the 4-byte context."""
    body = bytearray(length)
    body[1] = counter
    body[0] = e2e_crc(bytes(body), e2e_context(data_id, node, session))
    return bytes(body)


# ------------------------------------------------------------------ construction
def test_context_defaults_are_no_session_and_freshness_block_zero():
    assert e2e_context(7, 3) == bytes((7, 3, 0, 0))
    assert e2e_context(0x1FF, 0x102, 0x3A07, 0x123) == bytes((0xFF, 0x02, 0x07, 0x12))


def test_default_receiver_is_plain_node_0_no_session_max_delta_2_eight_bytes():
    rx = E2EReceiver(ENC_ID)
    assert rx.name == f"data id {ENC_ID}" and rx.session == 0 and not rx.extended
    assert rx.max_delta == 2 and rx.length == 8 and rx.max_age_s is None
    assert rx.check(_plain_frame(ENC_ID, 0), 0.0) is Verdict.OK
    assert rx.check(_plain_frame(ENC_ID, 2), 0.0) is Verdict.OK  # a jump of 2: within max_delta 2
    assert rx.check(_plain_frame(ENC_ID, 5), 0.0) is Verdict.WRONG_SEQUENCE  # a jump of 3: beyond it
    assert rx.check(_plain_frame(ENC_ID, 8, length=9), 0.0) is Verdict.CRC_ERROR
    assert rx.check(_plain_frame(ENC_ID, 4, node=1), 0.0) is Verdict.CRC_ERROR
    assert rx.check(_plain_frame(ENC_ID, 4, session=1), 0.0) is Verdict.CRC_ERROR


def test_receiver_name_is_the_given_one():
    assert E2EReceiver(5, name="Foo").name == "Foo"


@pytest.mark.parametrize("data_id", [0, 255])
def test_data_id_bounds_0_and_255_are_accepted(data_id):
    rx = E2EReceiver(data_id)
    assert rx.check(_plain_frame(data_id, 1), 0.0) is Verdict.OK


@pytest.mark.parametrize("data_id", [-1, 256, 1.0])
def test_data_id_outside_0_255_is_refused_naming_the_receiver(data_id):
    with pytest.raises(ProtocolError, match=f"data id {data_id}"):
        E2EReceiver(data_id)
    with pytest.raises(ProtocolError, match="^Foo: "):
        E2EReceiver(data_id, name="Foo")


def test_max_age_zero_is_accepted_and_any_wait_is_stale():
    rx = E2EReceiver(ENC_ID, max_age_s=0.0)
    assert rx.check(_plain_frame(ENC_ID, 0), 1.0, 1.0) is Verdict.OK
    assert rx.check(_plain_frame(ENC_ID, 1), 1.0 + 1e-9, 1.0) is Verdict.STALE


@pytest.mark.parametrize("bad", [-1e-9, -1.0, math.inf, math.nan])
def test_max_age_negative_infinite_or_nan_is_refused(bad):
    with pytest.raises(ProtocolError, match="max_age_s"):
        E2EReceiver(ENC_ID, max_age_s=bad)


def test_bad_alive_counter_start_is_refused_with_the_value():
    with pytest.raises(ProtocolError, match="16"):
        AliveCounter(16)
    assert AliveCounter(0).next() == 0


def test_reference_crc_refuses_a_payload_too_short_with_its_length():
    with pytest.raises(ProtocolError, match="got 1"):
        profile2_crc_reference(b"\x00", 1)


def test_reset_with_a_session_takes_it():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S)
    rx.reset(S + 1)
    assert rx.session == S + 1
    assert rx.check(_sp(0, session=S + 1), 0.0) is Verdict.OK
    rx.reset()
    assert rx.session == S + 1  # no session given: the same one


# ------------------------------------------------------------------ staleness
def test_a_frame_exactly_max_age_old_is_not_stale():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_age_s=0.5)
    assert rx.check(_enc(0), 1.5, 1.0) is Verdict.OK
    assert rx.check(_enc(1), 2.5, 1.999) is Verdict.STALE


def test_plain_first_frame_is_stale_when_it_waited_too_long():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_age_s=0.001)
    assert rx.check(_enc(3), 10.0, 9.0) is Verdict.STALE
    assert rx.last_counter == 3  # the genuine stream: the reference all the same


def test_extended_resync_frame_is_stale_when_it_waited_too_long():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_age_s=0.001)
    for fv in range(3):
        assert rx.check(_sp(fv), 1.0, 1.0) is Verdict.OK
    assert rx.check(_sp(40), 1.0, 1.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_sp(41), 10.0, 9.0) is Verdict.STALE
    assert rx.last_freshness == 41


# ------------------------------------------------------------------ loss accounting
def test_plain_losses_accumulate_over_gaps():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_delta=3)
    for c in (0, 2, 5, 6):  # 1 lost, then 2 lost
        assert rx.check(_enc(c), 0.0) is Verdict.OK
    assert rx.lost == 3


def test_plain_resync_counts_nothing_lost_and_keeps_earlier_losses():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_delta=2)
    for c in (0, 2):
        rx.check(_enc(c), 0.0)
    assert rx.lost == 1
    assert rx.check(_enc(9), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_enc(10), 0.0) is Verdict.OK  # resynchronised: how many were lost is unknown
    assert rx.lost == 1


def test_plain_resync_accepts_a_frame_max_delta_after_the_candidate():
    rx = CODEC.e2e_receiver("EncoderFeedback", max_delta=2)
    rx.check(_enc(0), 0.0)
    assert rx.check(_enc(8), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_enc(10), 0.0) is Verdict.OK
    assert rx.last_counter == 10


def test_extended_losses_accumulate_over_gaps():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=3)
    for fv in (0, 2, 5, 6):
        assert rx.check(_sp(fv), 0.0) is Verdict.OK
    assert rx.lost == 3


def test_extended_resync_counts_the_frames_skipped_exactly():
    """Frame counts are known in an extended stream: a resync from 5 over candidate 32 to 33 lost 26
    (6..31; the candidate arrived), added to what was lost before."""
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=2)
    for fv in (0, 1, 3, 4, 5):
        assert rx.check(_sp(fv), 0.0) is Verdict.OK
    assert rx.lost == 1
    assert rx.check(_sp(32), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_sp(33), 0.0) is Verdict.OK  # 31 and 33 are in different freshness blocks
    assert rx.last_freshness == 33 and rx.lost == 1 + 26


def test_extended_resync_accepts_a_frame_max_delta_after_the_candidate():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=2)
    rx.check(_sp(0), 0.0)
    assert rx.check(_sp(30), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_sp(32), 0.0) is Verdict.OK
    assert rx.last_freshness == 32 and rx.lost == 30  # 1..29 and 31 (the candidate 30 arrived)


def test_extended_candidate_exactly_at_the_window_edge_is_taken():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=2)
    rx.check(_sp(0), 0.0)
    assert rx.check(_sp(RESYNC_WINDOW), 0.0) is Verdict.WRONG_SEQUENCE
    assert rx.check(_sp(RESYNC_WINDOW + 1), 0.0) is Verdict.OK


def test_extended_repeat_of_the_first_frame_is_repeated():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S)
    assert rx.check(_sp(0), 0.0) is Verdict.OK
    assert rx.check(_sp(0), 0.0) is Verdict.REPEATED


def test_extended_reset_starts_again_at_frame_0_with_nothing_lost():
    rx = CODEC.e2e_receiver("TorqueSetpoint", session=S, max_delta=1)
    for fv in range(5):
        rx.check(_sp(fv), 0.0)
    rx.reset(S + 1)
    assert rx.check(_sp(0, session=S + 1), 0.0) is Verdict.OK
    assert rx.lost == 0 and rx.last_freshness == 0
