"""Raw payload surgery for fault injection (pure; bytes in, bytes out; everything from the DBC).

The codec refuses to encode NaN or out-of-range values, so bad-value frames are built here at the
bit level from the codec's :class:`~bench.protocol.codec.SignalSpec` layouts (Intel byte order),
then given a valid CRC so that only a value check can reject them. The CRC is affine in the payload
(:func:`~bench.protocol.e2e.crc_delta`), so a changed copy of a genuine frame gets the CRC it needs
in the original frame's context (node, session, freshness) without the injector knowing that context.
A frame the receiver expects at another frame count (a counter moved across a 16-frame block of a
12-bit freshness stream) keeps its old freshness byte and is refused as corrupt.
"""

from __future__ import annotations

import random
import struct
from typing import Any

from bench.protocol.codec import Codec, MessageSpec, SignalSpec
from bench.protocol.e2e import crc_delta
from bench.protocol.layout import COUNTER_SIGNAL, CRC_SIGNAL, MAX_MESSAGE_CLASS, make_id

__all__ = [
    "FLOAT32_MAX_BITS", "NONFINITE_BITS", "bad_value_payload", "complement_crc", "extreme_raw", "fix_crc",
    "nominal_payload", "physical_raw", "random_payload", "rebind_node", "set_counter", "set_raw",
    "unknown_ids", "value_targets",
]

FLOAT32_MAX_BITS = 0x7F7FFFFF
NONFINITE_BITS = {"nan": 0x7FC00000, "inf": 0x7F800000, "-inf": 0xFF800000}
_E2E = (CRC_SIGNAL, COUNTER_SIGNAL)


def set_raw(data: bytes, sg: SignalSpec, raw: int) -> bytes:
    """``data`` with the bit field of ``sg`` replaced by ``raw`` (two's complement if negative)."""
    n = len(data)
    x = int.from_bytes(data, "little")
    mask = (1 << sg.length) - 1
    x = (x & ~(mask << sg.start)) | ((raw & mask) << sg.start)
    return x.to_bytes(n, "little")


def extreme_raw(sg: SignalSpec, extreme: str) -> int:
    """Raw bit pattern of ``sg`` at ``extreme`` (max, min: DBC raw range; field_max, field_min: bit field)."""
    if sg.is_float:
        return FLOAT32_MAX_BITS if extreme in ("max", "field_max") else FLOAT32_MAX_BITS | 0x80000000
    if extreme == "max":
        return sg.raw_max
    if extreme == "min":
        return sg.raw_min
    if sg.is_signed:
        return (1 << (sg.length - 1)) - 1 if extreme == "field_max" else -(1 << (sg.length - 1))
    return (1 << sg.length) - 1 if extreme == "field_max" else 0


def fix_crc(spec: MessageSpec, data: bytes, like: bytes) -> bytes:
    """``data`` with the CRC it needs in the context of ``like`` (a genuine frame of the same stream);
    unprotected messages and wrong lengths unchanged."""
    if spec.e2e_data_id is None or len(data) != spec.length or len(like) != spec.length:
        return data
    return bytes((like[0] ^ crc_delta(like, data),)) + data[1:]


def complement_crc(spec: MessageSpec, data: bytes) -> bytes:
    """``data`` with every bit of its CRC field flipped: a CRC that is wrong whatever the context."""
    crc = spec.by_name[CRC_SIGNAL]
    return set_raw(data, crc, crc.raw_bits(data) ^ ((1 << crc.length) - 1))


def set_counter(spec: MessageSpec, data: bytes, counter: int) -> bytes:
    """Alive counter = ``counter`` (its low bits: the field's width, from the DBC), CRC recomputed for
    ``data``'s context."""
    return fix_crc(spec, set_raw(data, spec.by_name[COUNTER_SIGNAL], counter), data)


def value_targets(codec: Codec, name: str, signals: tuple[str, ...] | None, *,
                  floats_only: bool) -> tuple[SignalSpec, ...]:
    spec = codec.spec(name)
    skip = _E2E if spec.protected else ()
    if signals is not None:
        return tuple(spec.by_name[s] for s in signals)
    return tuple(s for s in spec.signals if s.name not in skip and (s.is_float or not floats_only))


def bad_value_payload(spec: MessageSpec, data: bytes, targets: tuple[SignalSpec, ...], *,
                      extreme: str | None = None, nonfinite: str | None = None) -> bytes:
    """``data`` with every target signal at its extreme / non-finite value, CRC recomputed."""
    original = data
    for sg in targets:
        raw = NONFINITE_BITS[nonfinite] if nonfinite is not None else extreme_raw(sg, extreme or "max")
        data = set_raw(data, sg, raw)
    return fix_crc(spec, data, original)


def nominal_payload(codec: Codec, name: str, node_id: int, counter: int = 0) -> tuple[int, bytes]:
    """A valid frame of ``name`` for ``node_id``: every value signal at the in-range value nearest 0
    (value tables: the smallest entry; a ``TargetNode`` signal: ``node_id``), counter and CRC valid."""
    spec = codec.spec(name)
    sigs: dict[str, Any] = {}
    for sg in spec.signals:
        if spec.protected and sg.name in _E2E:
            continue
        if sg.name == "TargetNode":
            sigs[sg.name] = node_id
        elif sg.choices:
            sigs[sg.name] = min(sg.choices)
        elif sg.is_float:
            sigs[sg.name] = 0.0
        else:
            lo = -float("inf") if sg.minimum is None else sg.minimum
            hi = float("inf") if sg.maximum is None else sg.maximum
            v = min(max(0.0, lo), hi)
            sigs[sg.name] = int(v) if sg.is_integer else v
    return codec.encode(name, sigs, node_id, counter if spec.protected else None)


def unknown_ids(codec: Codec, node_id: int = 1) -> list[int]:
    """One arbitration id (with ``node_id``) per 11-bit message class that the DBC does not define."""
    known = {s.message_class for s in codec.messages.values()}
    return [make_id(c, node_id) for c in range(MAX_MESSAGE_CLASS + 1) if c not in known]


def random_payload(rng: random.Random, length: int = 8) -> bytes:
    return bytes(rng.randrange(256) for _ in range(length))


def physical_raw(sg: SignalSpec, value: float) -> int:
    """Raw bit pattern of physical ``value`` in ``sg`` (float32 bits for float signals; not range checked)."""
    if sg.is_float:
        return struct.unpack("<I", struct.pack("<f", value))[0]
    return round((value - sg.offset) / sg.scale)


def rebind_node(codec: Codec, name: str, data: bytes, from_node: int, to_node: int) -> bytes:
    """``data`` (a genuine frame of ``name`` for ``from_node``) with the CRC the same payload has as a
    frame for ``to_node``, in the same session and at the same frame count: what ``to_node``'s sender
    sends. The difference is taken from the codec's own context, whatever it binds."""
    d = codec.compute_crc(name, data, from_node) ^ codec.compute_crc(name, data, to_node)
    return bytes((data[0] ^ d,)) + data[1:]
