"""The wire layout of :mod:`bench.protocol.layout`: the id structure, bit fields read straight from a
payload, and the packers :func:`compile_message` generates.

Every codec here is compiled inside the test from a small DBC text (a codec compiled at import time is
never the one a mutant changes: docs/mutation.md). Each test pins what a mutant of the module changed
and the rest of the mutation selection let through (issue 14).
"""

from __future__ import annotations

import pytest
from test_codec_dbc_rules import _PLAIN, _PROT, _VALS, dbc

from bench.errors import ProtocolError
from bench.protocol import Codec
from bench.protocol.layout import compile_message, make_id, split_id, with_node


def test_an_id_is_its_message_class_above_four_node_bits():
    assert split_id(0x123) == (0x12, 0x3) and split_id(0x7FF) == (0x7F, 0xF)
    assert make_id(0x12, 0x3) == 0x123 and make_id(0x7F, 0xF) == 0x7FF and make_id(0x01, 0x0) == 0x010
    assert with_node(0x123, 0x5) == 0x125  # the class kept, the node replaced ...
    assert with_node(0x12F, 0x0) == 0x120  # ... not or-ed into the old one
    assert with_node(0x7F0, 0xF) == 0x7FF


def test_a_bit_field_is_read_little_endian_from_its_start_bit():
    c = Codec.from_string(dbc())
    part = c.messages["Mix"].by_name["Part"]  # 24|4, signed: raw_bits gives the bits, unsigned
    ones = b"\xff" * 8
    assert part.raw_bits(ones) == 0xF  # exactly its 4 bits, none of its neighbours
    assert part.raw_bits(b"\x00\x00\x00\x0a\x00\x00\x00\x00") == 0xA  # byte 3, low nibble: little endian
    assert part.raw_bits(b"\x00\x00\x00\xa0\x00\x00\x00\x00") == 0x0  # byte 3's high nibble is the next field
    prot = c.messages["Prot"]
    assert prot.alive_counter(b"\x00\x07\x00\x00\x00\x00\x00\x00") == 7
    assert prot.alive_counter(b"\xff\xf3" + b"\xff" * 6) == 3


@pytest.mark.parametrize(("lo", "hi"), [(0, 127), (-64, 127), (-128, -1), (-128, 63), (-128, 126)])
def test_a_signed_range_narrower_than_its_field_is_checked_on_decode(lo, hi):
    """A signed 8-bit signal whose DBC range leaves out raw values of its field: those are refused."""
    text = dbc(messages=_PLAIN + _PROT + f'BO_ 65 Narrow: 8 A\n SG_ X : 0|8@1- (1,0) [{lo}|{hi}] "" B\n\n')
    c = Codec.from_string(text)
    for edge in (lo, hi):
        assert c.decode(65, bytes([edge & 0xFF]) + bytes(7)).signals == {"X": edge}
    for outside in (lo - 1, hi + 1):
        if -128 <= outside <= 127:
            with pytest.raises(ProtocolError, match=rf"Narrow \(0x041\): signal X raw value {outside} is outside "
                                                    rf"the DBC range \[{lo}, {hi}\]"):
                c.decode(65, bytes([outside & 0xFF]) + bytes(7))


def test_an_unprotected_message_packs_its_signals_named_crc_and_alive_counter():
    """Only an E2E protected message leaves CRC and AliveCounter to the caller; elsewhere they are data."""
    plain = ('BO_ 81 Plain: 8 A\n SG_ CRC : 0|8@1+ (1,0) [0|255] "" B\n'
             ' SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" B\n SG_ Z : 12|4@1+ (1,0) [0|15] "" B\n\n')
    c = Codec.from_string(dbc(messages=_PLAIN + _PROT + plain, vals=_VALS))
    spec = c.messages["Plain"]
    assert not spec.protected
    encode, decode, n_encoded = compile_message(spec)
    assert n_encoded == 3
    assert encode({"CRC": 0xAB, "AliveCounter": 5, "Z": 9}) == 0x95AB
    assert decode(b"\xab\x95" + bytes(6)) == {"CRC": 0xAB, "AliveCounter": 5, "Z": 9}
    fid, data = c.encode("Plain", {"CRC": 0xAB, "AliveCounter": 5, "Z": 9})
    assert (fid, data) == (81, b"\xab\x95" + bytes(6))
    # the protected message of the same DBC leaves both to the caller
    assert compile_message(c.messages["Prot"])[2] == 2


def test_a_signal_of_scale_0_is_refused_naming_it():
    """cantools loads a scale-0 signal without a range; it was accepted and every encode raised a bare
    ZeroDivisionError naming nothing (found by a mutant of raw_limits, issue 14)."""
    ok = 'BO_ 65 Zero: 8 A\n SG_ X : 0|8@1+ (1,0) [0|0] "" B\n\n'
    assert Codec.from_string(dbc(messages=_PLAIN + _PROT + ok)).encode("Zero", {"X": 3})[1][0] == 3
    with pytest.raises(ProtocolError, match=r"^Zero: signal X has scale 0: no value can be encoded$"):
        Codec.from_string(dbc(messages=_PLAIN + _PROT + ok.replace("(1,0)", "(0,0)")))
