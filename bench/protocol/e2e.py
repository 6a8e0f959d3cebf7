"""E2E protection in the style of AUTOSAR profile 2: CRC, sender counters, receiver classification.

Pure: bytes in, verdicts out; time is passed in by the caller, never read here.

Layout (checked against the DBC when the codec loads): byte 0 is the CRC, the low nibble of byte 1
is the alive counter 0..15. The CRC is CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xor-out 0xFF) over
bytes 1..n-1 followed by a 4-byte *context* ``(data id, node id, session byte, freshness byte)``
(:func:`e2e_context`). AUTOSAR profile 2 appends one data id byte; the three bytes more bind what a
4-bit counter cannot: the node the frame is for (a frame re-sent on another node's ID fails), the
session (a frame of an earlier session fails) and, for streams with 12 freshness bits, bits 4..11
of the sender's frame count (a frame replayed up to 4096 - max_delta frames later fails: 4 s of
1 kHz setpoints; one 4097 - d frames old has the freshness byte of the frame d ahead). A change confined to
one context byte is a burst of at most 8 bits, which CRC-8 always detects, so each of those
rejections is certain; a frame that differs in two context bytes at once (another session *and*
another freshness block) passes with probability 1/256 like any corruption CRC-8 cannot see.
``e2e_crc(payload, ctx) == compute_profile2_crc(payload + ctx[:3], ctx[3])`` of cantools, which the
tests check.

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
    "RESYNC_WINDOW",
    "AliveCounter",
    "E2EReceiver",
    "FrameCounter",
    "Verdict",
    "crc_delta",
    "e2e_context",
    "e2e_crc",
    "profile2_crc",
    "profile2_crc_reference",
]

#: Alive counter range of AUTOSAR E2E profile 2: 0..15, wraps 15 -> 0.
COUNTER_MODULO = 16
#: Extended-freshness receivers look this many frames ahead for a resynchronisation candidate.
RESYNC_WINDOW = 64
#: Consecutive in-sequence frames a receiver needs before it adopts a new sequence.
SYNC_FRAMES = 2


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


def e2e_context(data_id: int, node_id: int, session: int = 0, freshness: int = 0) -> bytes:
    """The 4 context bytes of a frame: data id, node id, low byte of the session, freshness bits 4..11."""
    return bytes((data_id & 0xFF, node_id & 0xFF, session & 0xFF, (freshness >> 4) & 0xFF))


def e2e_crc(payload: bytes, context: bytes) -> int:
    """CRC-8/AUTOSAR over ``payload[1:]`` then ``context`` (table driven)."""
    t = _TABLE
    c = _INIT
    for b in payload[1:]:
        c = t[c ^ b]
    for b in context:
        c = t[c ^ b]
    return c ^ _XOR_OUT


def crc_delta(old: bytes, new: bytes, context_len: int = 4) -> int:
    """What a CRC changes by when the payload goes from ``old`` to ``new`` (same length, same context).

    CRC-8 is affine: ``crc(new) == crc(old) ^ crc_delta(old, new)``, so a fault injector can keep a
    frame's CRC valid after changing its content without knowing the frame's context.
    """
    t = _TABLE
    c = 0
    for a, b in zip(old[1:], new[1:]):
        c = t[c ^ a ^ b]
    for _ in range(context_len):
        c = t[c]
    return c


def profile2_crc_reference(payload: bytes, data_id: int) -> int:
    """The same CRC computed by cantools' own ``compute_profile2_crc`` (reference; slower)."""
    crc = compute_profile2_crc(payload, data_id)
    if crc is None:
        raise ProtocolError(f"E2E profile 2 needs at least 2 bytes, got {len(payload)}")
    return int(crc)


class FrameCounter:
    """Sender side frame count of one stream: ``next()`` returns 0, 1, 2, ... (never wraps).

    The alive counter on the wire is ``value & 0xF``; extended-freshness streams also bind bits 4..11
    into the CRC. ``reset()`` starts again at 0 (a new session).
    """

    __slots__ = ("_value",)

    def __init__(self) -> None:
        self._value = 0

    def next(self) -> int:
        v = self._value
        self._value = v + 1
        return v

    def reset(self) -> None:
        self._value = 0

    @property
    def peek(self) -> int:
        """The value the next ``next()`` returns."""
        return self._value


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
    CRC_ERROR = "CRC_ERROR"  # CRC mismatch or wrong length (or a replay: its freshness is wrong)
    REPEATED = "REPEATED"  # a genuine copy of the last accepted frame
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  # genuine, but the counter jumped by more than max_delta
    STALE = "STALE"  # genuine and in sequence, but received more than max_age_s before it was processed


class E2EReceiver:
    """Receiver side E2E check of one message stream (one message for one node, in one session).

    ``check(data, now_s, received_s=None) -> Verdict``. The rule that makes it safe: **a refused
    frame never moves the receiver's sequence reference**; only an OK frame does, and a STALE one: it
    is the genuine next frame of the stream, refused only because it waited too long to be used (a
    receiver descheduled for a while must not then also refuse the first fresh frames as out of
    sequence).

    Plain streams (4 freshness bits; context freshness byte 0):

    1. wrong length or CRC mismatch -> CRC_ERROR;
    2. no reference yet (new receiver or ``reset()``): OK unless stale; it becomes the reference;
    3. delta = (counter - reference) mod 16: 0 -> REPEATED; 1..max_delta -> STALE if
       ``now_s - received_s > max_age_s``, else OK (``delta - 1`` frames counted ``lost``);
       above max_delta -> WRONG_SEQUENCE (a STALE frame still becomes the reference). As in AUTOSAR P02, a receiver that lost the sequence
       resynchronises only on consecutive frames: a wrong-sequence frame becomes a *candidate*, and the
       next genuine frame 1..max_delta after the candidate is accepted and becomes the reference.

    Extended streams (12 freshness bits): the sender's frame count ``fv`` (from 0 at session start)
    puts ``fv & 0xF`` on the wire and bits 4..11 in the CRC context, so the receiver only accepts the
    frame count it expects: the next frame after the reference with this counter, at most max_delta
    ahead. Anything older (a replay of any age up to 4096 - max_delta frames) fails the CRC. After a gap longer
    than max_delta (lost frames), a genuine frame up to :data:`RESYNC_WINDOW` ahead becomes the
    candidate and the next consecutive one is accepted; a receiver never moves backwards.
    """

    __slots__ = ("data_id", "max_delta", "max_age_s", "length", "name", "counts", "lost", "extended",
                 "_last", "_pending", "_prefix", "_node", "_session")

    def __init__(
        self,
        data_id: int,
        *,
        node_id: int = 0,
        session: int = 0,
        extended: bool = False,
        max_delta: int = 2,
        max_age_s: float | None = None,
        length: int = 8,
        name: str = "",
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
        self.extended = extended
        self.counts: dict[Verdict, int] = {v: 0 for v in Verdict}
        self.lost = 0
        self._node = node_id
        self._session = session
        self._prefix = e2e_context(data_id, node_id, session)[:3]
        self._last: int | None = -1 if extended else None
        self._pending: int | None = None

    def reset(self, session: int | None = None) -> None:
        """Forget the sequence reference (a new session: ``session`` is its value); keeps the counts."""
        if session is not None:
            self._session = session
            self._prefix = e2e_context(self.data_id, self._node, session)[:3]
        self._last = -1 if self.extended else None
        self._pending = None

    @property
    def session(self) -> int:
        return self._session

    @property
    def last_counter(self) -> int | None:
        """Alive counter of the reference frame (None: no reference)."""
        last = self._last
        return None if last is None or last < 0 else last & 0x0F

    @property
    def last_freshness(self) -> int | None:
        """Frame count of the reference frame of an extended stream (None: none yet)."""
        last = self._last
        return None if last is None or last < 0 or not self.extended else last

    @property
    def rejected(self) -> int:
        c = self.counts
        return c[Verdict.CRC_ERROR] + c[Verdict.REPEATED] + c[Verdict.WRONG_SEQUENCE] + c[Verdict.STALE]

    def check(self, data: bytes, now_s: float, received_s: float | None = None) -> Verdict:
        if len(data) != self.length:
            verdict = Verdict.CRC_ERROR
        elif self.extended:
            verdict = self._classify_extended(data, now_s, received_s)
        else:
            verdict = self._classify_plain(data, now_s, received_s)
        self.counts[verdict] += 1
        return verdict

    def _crc_ok(self, data: bytes, fv: int) -> bool:
        return e2e_crc(data, self._prefix + bytes(((fv >> 4) & 0xFF,))) == data[0]

    def _stale(self, now_s: float, received_s: float | None) -> bool:
        return received_s is not None and self.max_age_s is not None and now_s - received_s > self.max_age_s

    def _classify_plain(self, data: bytes, now_s: float, received_s: float | None) -> Verdict:
        if not self._crc_ok(data, 0):
            return Verdict.CRC_ERROR
        counter = data[1] & 0x0F
        last = self._last
        if last is None:
            self._last = counter
            return Verdict.STALE if self._stale(now_s, received_s) else Verdict.OK
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return Verdict.REPEATED
        if delta > self.max_delta:
            pending = self._pending
            if pending is None or not 1 <= (counter - pending) % COUNTER_MODULO <= self.max_delta:
                self._pending = counter
                return Verdict.WRONG_SEQUENCE
            delta = 1  # resynchronised on two consecutive frames: nothing known about what was lost
        self._last = counter
        self._pending = None
        self.lost += delta - 1
        return Verdict.STALE if self._stale(now_s, received_s) else Verdict.OK

    def _classify_extended(self, data: bytes, now_s: float, received_s: float | None) -> Verdict:
        counter = data[1] & 0x0F
        last = self._last
        assert last is not None
        step = (counter - last) % COUNTER_MODULO or COUNTER_MODULO
        fv = last + step
        if step <= self.max_delta and self._crc_ok(data, fv):
            self._last = fv
            self._pending = None
            self.lost += step - 1
            return Verdict.STALE if self._stale(now_s, received_s) else Verdict.OK
        if step == COUNTER_MODULO and last >= 0 and self._crc_ok(data, last):
            return Verdict.REPEATED
        pending = self._pending
        if pending is not None:
            pstep = (counter - pending) % COUNTER_MODULO or COUNTER_MODULO
            if pstep <= self.max_delta and self._crc_ok(data, pending + pstep):
                self.lost += pending + pstep - last - 2
                self._last = pending + pstep
                self._pending = None
                return Verdict.STALE if self._stale(now_s, received_s) else Verdict.OK
        cand = fv
        while cand <= last + RESYNC_WINDOW:
            if cand > last + self.max_delta and self._crc_ok(data, cand):
                self._pending = cand
                return Verdict.WRONG_SEQUENCE
            cand += COUNTER_MODULO
        return Verdict.CRC_ERROR
