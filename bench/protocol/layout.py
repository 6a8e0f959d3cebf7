"""The wire layout from the DBC: ID structure, message and signal layouts, and the compiler that
turns one message's layout into generated fast packers.

ID structure: ``arbitration_id = (message_class << NODE_BITS) | node_id`` (:func:`split_id`,
:func:`with_node`). Nothing outside :mod:`bench.protocol` needs to know the shift or the mask.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from bench.errors import ProtocolError

__all__ = ["COUNTER_SIGNAL", "CRC_SIGNAL", "FLOAT32_MAX", "MAX_MESSAGE_CLASS", "MAX_STD_ID", "NODE_BITS", "NODE_MASK",
           "BadValue", "MessageSpec", "SignalSpec", "compile_message", "make_id", "signal_spec", "split_id",
           "with_node"]

NODE_BITS = 4
NODE_MASK = (1 << NODE_BITS) - 1
MAX_STD_ID = 0x7FF
#: the largest message class an 11-bit id can carry
MAX_MESSAGE_CLASS = MAX_STD_ID >> NODE_BITS
FLOAT32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"

def split_id(arbitration_id: int) -> tuple[int, int]:
    """``(message class, node id)`` of an 11-bit arbitration id."""
    return arbitration_id >> NODE_BITS, arbitration_id & NODE_MASK


def make_id(message_class: int, node_id: int) -> int:
    """The arbitration id of message class ``message_class`` for node ``node_id``."""
    return (message_class << NODE_BITS) | node_id


def with_node(arbitration_id: int, node_id: int) -> int:
    """The same message's arbitration id for node ``node_id``."""
    return (arbitration_id & ~NODE_MASK) | node_id


@dataclass(frozen=True)
class SignalSpec:  # noqa: D101 - fields mirror cantools.Signal
    name: str
    start: int
    length: int
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str | None
    comment: str | None
    choices: Mapping[int, str]
    raw_min: int
    raw_max: int

    @property
    def is_integer(self) -> bool:
        """Integer signal: scale 1, offset 0, not float; decoded values are Python ints."""
        return not self.is_float and self.scale == 1 and self.offset == 0

    @property
    def resolution(self) -> float:
        """One raw step in physical units."""
        return abs(self.scale)

    def raw_bits(self, data: bytes) -> int:
        """The signal's bit field in ``data`` as an unsigned int (no sign, no scaling, no checks)."""
        return (int.from_bytes(data, "little") >> self.start) & ((1 << self.length) - 1)


@dataclass(frozen=True)
class MessageSpec:
    """One DBC message: its class (ID >> 4), layout, senders and E2E attributes."""

    name: str
    frame_id: int  # as in the DBC (node id 1)
    message_class: int
    length: int
    senders: tuple[str, ...]
    comment: str | None
    signals: tuple[SignalSpec, ...]
    e2e_data_id: int | None
    by_name: Mapping[str, SignalSpec] = field(repr=False)
    e2e_session: bool = False  # the CRC context carries the driver session (DBC attribute E2ESession)
    e2e_extended: bool = False  # 12 freshness bits: bits 4..11 of the frame count in the CRC context

    @property
    def protected(self) -> bool:
        """E2E protected (CRC and alive counter)."""
        return self.e2e_data_id is not None

    def frame_id_for(self, node_id: int) -> int:
        """The arbitration id of this message sent by (or to) node ``node_id``."""
        return (self.message_class << NODE_BITS) | node_id

    def alive_counter(self, data: bytes) -> int:
        """The AliveCounter field of a protected frame's payload."""
        return self.by_name[COUNTER_SIGNAL].raw_bits(data)


def raw_limits(sig: Any, msg_name: str) -> tuple[int, int]:
    """The raw ``(min, max)`` of a cantools signal: its DBC range in raw steps (refused if it does not fit)."""
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    if sig.is_float:
        return lo, hi
    conv = sig.conversion
    rmin = lo if sig.minimum is None else conv.numeric_scaled_to_raw(sig.minimum)
    rmax = hi if sig.maximum is None else conv.numeric_scaled_to_raw(sig.maximum)
    if conv.scale < 0:
        rmin, rmax = rmax, rmin
    if not lo <= rmin <= rmax <= hi:
        raise ProtocolError(
            f"{msg_name}: DBC range [{sig.minimum}, {sig.maximum}] of signal {sig.name} does not fit "
            f"its {sig.length}-bit {'signed' if sig.is_signed else 'unsigned'} raw range [{lo}, {hi}]"
        )
    return int(rmin), int(rmax)


def signal_spec(sig: Any, msg_name: str) -> SignalSpec:
    """A cantools signal as a :class:`SignalSpec` (Intel, unmultiplexed, float signals 32-bit unscaled)."""
    if sig.byte_order != "little_endian":
        raise ProtocolError(f"{msg_name}: signal {sig.name} is big endian; the protocol is Intel only")
    if sig.is_float and sig.length != 32:
        raise ProtocolError(f"{msg_name}: float signal {sig.name} must be 32 bits, is {sig.length}")
    if sig.is_float and (sig.scale != 1 or sig.offset != 0):
        raise ProtocolError(f"{msg_name}: float signal {sig.name} must have scale 1 and offset 0")
    if sig.is_multiplexer or sig.multiplexer_ids:
        raise ProtocolError(f"{msg_name}: multiplexed signal {sig.name} is not supported")
    if sig.scale == 0:  # cantools loads it without a range; every encode would divide by zero
        raise ProtocolError(f"{msg_name}: signal {sig.name} has scale 0: no value can be encoded")
    rmin, rmax = raw_limits(sig, msg_name)
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    return SignalSpec(
        name=sig.name, start=sig.start, length=sig.length, is_signed=sig.is_signed,
        is_float=sig.is_float, scale=sig.scale, offset=sig.offset, minimum=sig.minimum,
        maximum=sig.maximum, unit=sig.unit, comment=sig.comment, choices=choices,
        raw_min=rmin, raw_max=rmax,
    )


class BadValue(Exception):
    """Internal: the fast path met a value it refuses; the slow path names the reason."""


def compile_message(spec: MessageSpec) -> tuple[Callable, Callable, int]:
    """Generate the fast encoder/decoder of one message from its cantools signal definitions.

    encode(signals) -> int packs every signal except CRC/AliveCounter of protected messages (those are
    or-ed in by the caller); decode(data) -> dict unpacks all signals.
    """
    ns: dict[str, Any] = {"_round": round, "_Bad": BadValue, "_from_bytes": int.from_bytes,
                          "_pack_f": struct.Struct("<f").pack,
                          "_unpack_f": struct.Struct("<f").unpack_from}
    enc = ["def encode(s):", "    x = 0"]
    dec = ["def decode(data):", "    x = _from_bytes(data, 'little')", "    d = {}"]
    skip = {CRC_SIGNAL, COUNTER_SIGNAL} if spec.protected else set()
    n_enc = 0
    for i, sg in enumerate(spec.signals):
        mask = (1 << sg.length) - 1
        key = repr(sg.name)
        # ---------------- encode
        if sg.name not in skip:
            n_enc += 1
            enc.append(f"    v = s[{key}]")
            if sg.choices:
                ns[f"_ch{i}"] = {v: k for k, v in sg.choices.items()}
                enc.append(f"    if v.__class__ is str: v = _ch{i}[v]")
            if sg.is_float:
                enc.append(f"    if not ({-FLOAT32_MAX!r} <= v <= {FLOAT32_MAX!r}): raise _Bad")
                enc.append(f"    x |= _from_bytes(_pack_f(v), 'little') << {sg.start}")
            else:
                tol = abs(sg.scale) * 1e-6  # cantools' own tolerance
                lo = -math.inf if sg.minimum is None else sg.minimum - tol
                hi = math.inf if sg.maximum is None else sg.maximum + tol
                ns[f"_lo{i}"], ns[f"_hi{i}"] = lo, hi
                enc.append(f"    if not (_lo{i} <= v <= _hi{i}): raise _Bad")
                if sg.is_integer:
                    enc.append("    r = _round(v)")
                elif sg.offset == 0:
                    enc.append(f"    r = _round(v / {sg.scale!r})")
                else:
                    enc.append(f"    r = _round((v - {sg.offset!r}) / {sg.scale!r})")
                enc.append(f"    if not ({sg.raw_min} <= r <= {sg.raw_max}): raise _Bad")
                if sg.is_signed:
                    enc.append(f"    x |= (r & {mask:#x}) << {sg.start}")
                else:
                    enc.append(f"    x |= r << {sg.start}")
        # ---------------- decode
        if sg.is_float and sg.start % 8 == 0:
            dec.append(f"    d[{key}] = _unpack_f(data, {sg.start // 8})[0]")
            continue
        dec.append(f"    r = (x >> {sg.start}) & {mask:#x}" if sg.start else f"    r = x & {mask:#x}")
        if sg.is_float:
            dec.append(f"    d[{key}] = _unpack_f(r.to_bytes(4, 'little'))[0]")
            continue
        if sg.is_signed:
            dec.append(f"    if r & {1 << (sg.length - 1):#x}: r -= {1 << sg.length:#x}")
        full = (-(1 << (sg.length - 1)), (1 << (sg.length - 1)) - 1) if sg.is_signed \
            else (0, mask)
        if (sg.raw_min, sg.raw_max) != full:
            dec.append(f"    if not ({sg.raw_min} <= r <= {sg.raw_max}): raise _Bad({key})")
        if sg.is_integer:
            dec.append(f"    d[{key}] = r")
        elif sg.offset == 0:
            dec.append(f"    d[{key}] = r * {sg.scale!r}")
        else:
            dec.append(f"    d[{key}] = r * {sg.scale!r} + {sg.offset!r}")
    enc.append("    return x")
    dec.append("    return d")
    src = "\n".join(enc) + "\n\n" + "\n".join(dec) + "\n"
    exec(compile(src, f"<sea_bench codec {spec.name}>", "exec"), ns)  # noqa: S102 - generated from the DBC
    return ns["encode"], ns["decode"], n_enc
