"""AUTOSAR E2E profile 2 helpers: CRC, sender alive counter, receiver classification.

Pure: bytes in, verdicts out; time is passed in by the caller, never read here.

Profile 2 layout (checked against the DBC when the codec loads): byte 0 is the CRC, the low nibble
of byte 1 is the alive counter 0..15 (counted modulo 16, as AUTOSAR profile 2 does). The CRC is
CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xor-out 0xFF) over bytes 1..n-1 followed by the message's
data id: exactly ``cantools.autosar.end_to_end.compute_profile2_crc(payload, data_id)``.

``profile2_crc`` computes the same value from a 256-entry table that is built once from crccheck's
``Crc8Autosar`` (the implementation cantools itself calls); the tests check it equals cantools'
function on random payloads. It is ~10x faster than cantools' bit-serial path (see
``benchmarks/bench_protocol.py``), which matters in a 5 kHz Python loop.
"""

from __future__ import annotations

import enum
from collections.abc import Callable

import crccheck
from cantools.autosar.end_to_end import compute_profile2_crc

from bench.errors import ProtocolError

__all__ = [
    "COUNTER_MODULO",
    "AliveCounter",
    "E2EReceiver",
    "Verdict",
    "profile2_crc",
    "profile2_crc_reference",
]

#: Alive counter range of AUTOSAR E2E profile 2: 0..15, wraps 15 -> 0.
COUNTER_MODULO = 16


def _build_table() -> tuple[int, ...]:
    # T[i] = CRC register after feeding byte i into a register holding 0 (no xor-out), from crccheck:
    # Crc8Autosar.calc(bytes([i]), initvalue=0) applies xor-out 0xFF, so undo it.
    crc = crccheck.crc.Crc8Autosar
    xor_out = crc.xor_output()
    return tuple(int(crc.calc(bytes([i]), initvalue=0)) ^ xor_out for i in range(256))


_TABLE = _build_table()
_INIT = crccheck.crc.Crc8Autosar._initvalue
_XOR_OUT = crccheck.crc.Crc8Autosar.xor_output()


def profile2_crc(payload: bytes, data_id: int) -> int:
    """CRC of a profile-2 frame: CRC-8/AUTOSAR over ``payload[1:]`` then ``data_id`` (table driven)."""
    t = _TABLE
    c = _INIT
    for b in payload[1:]:
        c = t[c ^ b]
    return t[c ^ data_id] ^ _XOR_OUT


def profile2_crc_reference(payload: bytes, data_id: int) -> int:
    """The same CRC computed by cantools' own ``compute_profile2_crc`` (reference; slower)."""
    crc = compute_profile2_crc(payload, data_id)
    if crc is None:
        raise ProtocolError(f"E2E profile 2 needs at least 2 bytes, got {len(payload)}")
    return int(crc)


class AliveCounter:
    """Sender side alive counter: ``next()`` returns 0, 1, ..., 15, 0, 1, ..."""

    __slots__ = ("_value",)

    def __init__(self, start: int = 0) -> None:
        if not isinstance(start, int) or not 0 <= start < COUNTER_MODULO:
            raise ProtocolError(f"alive counter start must be an int in 0..15, got {start!r}")
        self._value = start

    def next(self) -> int:
        v = self._value
        self._value = (v + 1) % COUNTER_MODULO
        return v

    __next__ = next

    def __iter__(self) -> AliveCounter:
        return self

    @property
    def peek(self) -> int:
        """The value the next ``next()`` returns."""
        return self._value


class Verdict(str, enum.Enum):
    """Classification of one received protected frame. Only OK frames may feed a watchdog."""

    OK = "OK"
    CRC_ERROR = "CRC_ERROR"  # CRC mismatch or wrong length: nothing in the frame is trusted
    REPEATED = "REPEATED"  # same alive counter as the last accepted frame
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  # counter jumped by more than max_delta (mod 16)
    STALE = "STALE"  # valid, but received more than max_age_s before it was processed


class E2EReceiver:
    """Receiver side E2E check of one message stream (one message from one node).

    ``check(data, now_s, received_s=None) -> Verdict``, in this order:

    1. length != expected or CRC mismatch -> CRC_ERROR (the stream state is not touched);
    2. ``received_s`` given, ``max_age_s`` set and ``now_s - received_s > max_age_s`` -> STALE
       (the frame is genuine, so its counter still becomes the sequence reference);
    3. delta = (counter - last accepted counter) mod 16:
       delta == 0 -> REPEATED (state unchanged); 1 <= delta <= max_delta -> OK (``delta - 1``
       frames were lost and are added to ``lost``); delta > max_delta -> WRONG_SEQUENCE; the
       receiver resynchronises on that counter, so the next frame in sequence is OK again.
    The first frame after construction or ``reset()`` has no reference and is OK if its CRC is
    valid and it is not stale.

    ``counts`` holds how many frames got each verdict; ``rejected`` is the sum of the non-OK ones.
    """

    __slots__ = ("data_id", "max_delta", "max_age_s", "length", "name", "counts", "lost",
                 "_last", "_crc")

    def __init__(
        self,
        data_id: int,
        *,
        max_delta: int = 2,
        max_age_s: float | None = None,
        length: int = 8,
        name: str = "",
        crc: Callable[[bytes, int], int] = profile2_crc,
    ) -> None:
        label = name or f"data id {data_id}"
        if not isinstance(data_id, int) or not 0 <= data_id <= 255:
            raise ProtocolError(f"{label}: E2E data id must be an int in 0..255, got {data_id!r}")
        if not isinstance(max_delta, int) or not 1 <= max_delta < COUNTER_MODULO:
            raise ProtocolError(f"{label}: max_delta must be an int in 1..15, got {max_delta!r}")
        if max_age_s is not None and not (max_age_s >= 0.0 and max_age_s < float("inf")):
            raise ProtocolError(f"{label}: max_age_s must be finite and >= 0, got {max_age_s!r}")
        self.data_id = data_id
        self.max_delta = max_delta
        self.max_age_s = max_age_s
        self.length = length
        self.name = label
        self._crc = crc
        self.counts: dict[Verdict, int] = {v: 0 for v in Verdict}
        self.lost = 0
        self._last: int | None = None

    def reset(self) -> None:
        """Forget the sequence reference (e.g. after the sender restarted); keeps the counts."""
        self._last = None

    @property
    def last_counter(self) -> int | None:
        return self._last

    @property
    def rejected(self) -> int:
        c = self.counts
        return c[Verdict.CRC_ERROR] + c[Verdict.REPEATED] + c[Verdict.WRONG_SEQUENCE] + c[Verdict.STALE]

    def check(self, data: bytes, now_s: float, received_s: float | None = None) -> Verdict:
        verdict = self._classify(data, now_s, received_s)
        self.counts[verdict] += 1
        return verdict

    def _classify(self, data: bytes, now_s: float, received_s: float | None) -> Verdict:
        if len(data) != self.length or self._crc(data, self.data_id) != data[0]:
            return Verdict.CRC_ERROR
        counter = data[1] & 0x0F
        last = self._last
        if (received_s is not None and self.max_age_s is not None
                and now_s - received_s > self.max_age_s):
            self._last = counter
            return Verdict.STALE
        if last is None:
            self._last = counter
            return Verdict.OK
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return Verdict.REPEATED
        self._last = counter
        if delta > self.max_delta:
            return Verdict.WRONG_SEQUENCE
        self.lost += delta - 1
        return Verdict.OK
