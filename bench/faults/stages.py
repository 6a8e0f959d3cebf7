"""The stages of :class:`~bench.faults.bus.FaultyBus`: one per fault, in the injector's list order.

A :class:`FrameStage` acts on the node's own outgoing frames (``process`` a frame, ``release`` held
ones when due); a :class:`GenStage` generates frames at its rate while its window is open. Stages are
the bus's friends: they use its codec, clock and alive-counter bookkeeping. Every injection is an
:class:`Injection`. The attack stages (issue 12) build on these in :mod:`bench.faults.attacks`.
"""

from __future__ import annotations

import collections
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench.faults import payloads as pl
from bench.faults.spec import Corrupt, Delay, Drop, Duplicate, Flood, Foreign, NonFinite, OutOfRange, Reorder
from bench.protocol.e2e import COUNTER_MODULO
from bench.protocol.layout import NODE_BITS, split_id

if TYPE_CHECKING:
    from bench.faults.bus import FaultyBus

__all__ = ["INF", "FrameStage", "Frame2", "GenStage", "Injection", "Stage", "make_stage"]

INF = math.inf
Frame2 = tuple[int, bytes]


@dataclass(frozen=True, slots=True)
class Injection:
    """One injected fault event.

    ``t_s``: when the fault acted on the frame (it entered the fault; for generated frames: when sent);
    ``t_sent_s``: when the resulting frame(s) went to the bus (None: dropped); ``original``: the frame
    as the fault received it (None for generated frames); ``sent``: what went out instead (empty:
    nothing). ``fault``: index of the fault in the injector's list.
    """

    t_s: float
    type: str
    node: str
    message: str | None
    arbitration_id: int
    original: bytes | None
    sent: tuple[bytes, ...]
    t_sent_s: float | None
    fault: int
    how: str | None = None
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s, "type": self.type, "how": self.how, "node": self.node,
            "message": self.message, "arbitration_id": self.arbitration_id,
            "original": None if self.original is None else self.original.hex(),
            "sent": [b.hex() for b in self.sent], "t_sent_s": self.t_sent_s, "fault": self.fault,
            **({"detail": self.detail} if self.detail else {}),
        }


# ------------------------------------------------------------------------------------------------
# stages
# ------------------------------------------------------------------------------------------------
class Stage:
    """Runtime state of one fault."""

    held = False  # has frames waiting for release

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        self.bus, self.index, self.spec = bus, index, spec
        self.t_start = spec.t_start_s
        self.t_end = INF if spec.t_end_s is None else spec.t_end_s
        self.on = False

    def edge(self, now: float) -> float:
        """Next window edge after ``now``."""
        if now < self.t_start:
            return self.t_start
        return self.t_end if now < self.t_end else INF

    def record(self, t: float, fid: int, original: bytes | None, sent: Sequence[bytes],
               t_sent: float | None, how: str | None = None, **detail: Any) -> None:
        self.bus._record(Injection(t, self.spec.type, self.spec.node, self.bus._name(fid), fid,
                                   original, tuple(sent), t_sent, self.index, how, detail))


class FrameStage(Stage):
    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.classes = None if spec.message == "*" else bus._codec.spec(spec.message).message_class
        self.n = 0
        self.rng = random.Random(spec.seed)
        self.every_n = spec.every_n
        self.prob = spec.probability

    def matches(self, fid: int) -> bool:
        return self.classes is None or fid >> NODE_BITS == self.classes

    def select(self) -> bool:
        if self.prob is not None:
            return self.rng.random() < self.prob
        self.n += 1
        return self.n % self.every_n == 0

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:  # pragma: no cover - abstract
        raise NotImplementedError

    def release(self, now: float, flush: bool = False) -> list[Frame2]:
        return []

    def next_due(self) -> float:
        return INF


class _DropStage(FrameStage):
    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and self.select():
            self.record(now, fid, data, (), None)
            return []
        return [(fid, data)]


class _DuplicateStage(FrameStage):
    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and self.select():
            k = 1 + self.spec.copies
            self.record(now, fid, data, (data,) * k, now, copies=self.spec.copies)
            return [(fid, data)] * k
        return [(fid, data)]


class _DelayStage(FrameStage):
    def __init__(self, bus: FaultyBus, index: int, spec: Delay) -> None:
        super().__init__(bus, index, spec)
        self.queue: collections.deque[tuple[float, float, int, bytes]] = collections.deque()

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and self.select():
            self.queue.append((now + self.spec.delay_s, now, fid, data))
            self.held = True
            return []
        return [(fid, data)]

    def release(self, now: float, flush: bool = False) -> list[Frame2]:
        out = []
        q = self.queue
        while q and (flush or q[0][0] <= now):
            _, t_in, fid, data = q.popleft()
            self.record(t_in, fid, data, (data,), now, delay_s=self.spec.delay_s, held_s=now - t_in)
            out.append((fid, data))
        self.held = bool(q)
        return out

    def next_due(self) -> float:
        return self.queue[0][0] if self.queue else INF


class _ReorderStage(FrameStage):
    def __init__(self, bus: FaultyBus, index: int, spec: Reorder) -> None:
        super().__init__(bus, index, spec)
        self.holding: dict[int, tuple[float, bytes]] = {}

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        h = self.holding.pop(fid, None)
        if h is not None:
            self.held = bool(self.holding)
            self.record(h[0], fid, h[1], (h[1],), now, released_after=data.hex())
            return [(fid, data), (fid, h[1])]
        if self.matches(fid) and self.select():
            self.holding[fid] = (now, data)
            self.held = True
            return []
        return [(fid, data)]

    def release(self, now: float, flush: bool = False) -> list[Frame2]:
        out = []
        for fid, (t_in, data) in list(self.holding.items()):
            if flush or now - t_in >= self.spec.max_hold_s:
                del self.holding[fid]
                self.record(t_in, fid, data, (data,), now, released_after=None)
                out.append((fid, data))
        self.held = bool(self.holding)
        return out

    def next_due(self) -> float:
        if not self.holding:
            return INF
        return min(t for t, _ in self.holding.values()) + self.spec.max_hold_s


class _CorruptStage(FrameStage):
    def __init__(self, bus: FaultyBus, index: int, spec: Corrupt) -> None:
        super().__init__(bus, index, spec)
        self.bit_rng = random.Random(spec.seed ^ 0x5EA)
        self.last_counter: dict[int, int] = {}

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if not self.matches(fid):
            return [(fid, data)]
        how = self.spec.how
        mspec = self.bus._spec_of(fid)
        protected = mspec is not None and mspec.protected and len(data) == mspec.length
        if how == "stale_counter":
            if not protected:
                return [(fid, data)]
            prev = self.last_counter.get(fid)
            cur = mspec.alive_counter(data)
            if self.select():
                stale = (cur - 1) % COUNTER_MODULO if prev is None else prev
                new = pl.set_counter(mspec, data, stale)
                self.record(now, fid, data, (new,), now, how, counter=cur, sent_counter=stale)
                data = new
            self.last_counter[fid] = mspec.alive_counter(data)
            return [(fid, data)]
        if how == "bad_crc":
            if not protected or not self.select():
                return [(fid, data)]
            new = pl.complement_crc(mspec, data)  # the sender's CRC is right: its complement is not
        elif how == "bit_flip":
            if not data or not self.select():
                return [(fid, data)]
            nbits = 8 * len(data)
            bit = (self.spec.bit if self.spec.bit is not None else self.bit_rng.randrange(64)) % nbits
            b = bytearray(data)
            b[bit >> 3] ^= 1 << (bit & 7)
            new = bytes(b)
            self.record(now, fid, data, (new,), now, how, bit=bit)
            return [(fid, new)]
        else:  # wrong_dlc
            dlc = self.spec.dlc
            if len(data) <= dlc or not self.select():
                return [(fid, data)]
            new = data[:dlc]
        self.record(now, fid, data, (new,), now, how)
        return [(fid, new)]


class _ValueStage(FrameStage):
    """out_of_range / nonfinite, replace mode."""

    def __init__(self, bus: FaultyBus, index: int, spec: OutOfRange | NonFinite) -> None:
        super().__init__(bus, index, spec)
        self.targets: dict[int, tuple[Any, tuple[Any, ...]]] = {}  # message class -> (spec, targets)
        names = list(bus._codec.messages) if spec.message == "*" else [spec.message]
        floats = isinstance(spec, NonFinite)
        for n in names:
            t = pl.value_targets(bus._codec, n, spec.signals, floats_only=floats)
            if t:
                ms = bus._codec.spec(n)
                self.targets[ms.message_class] = (ms, t)

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        entry = self.targets.get(fid >> NODE_BITS)
        if entry is None or len(data) != entry[0].length or not self.select():
            return [(fid, data)]
        new = _bad(entry[0], data, entry[1], self.spec)
        self.record(now, fid, data, (new,), now, signals=[s.name for s in entry[1]])
        return [(fid, new)]


def _bad(mspec: Any, data: bytes, targets: tuple[Any, ...], spec: OutOfRange | NonFinite) -> bytes:
    if isinstance(spec, NonFinite):
        return pl.bad_value_payload(mspec, data, targets, nonfinite=spec.value)
    return pl.bad_value_payload(mspec, data, targets, extreme=spec.extreme)


class GenStage(Stage):
    """Generated traffic at ``rate_hz`` while the window is open."""

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.period = 1.0 / spec.rate_hz
        self.k = 0  # frames due so far (including skipped ones)
        self.skipped = 0

    def next_due(self) -> float:
        t = self.t_start + self.k * self.period
        return t if t < self.t_end else INF

    def generate(self, now: float, max_burst: int) -> None:
        sent = 0
        while True:
            t = self.t_start + self.k * self.period
            if t > now or t >= self.t_end:
                return
            if sent >= max_burst:  # stalled: drop the backlog instead of bursting it
                behind = int((min(now, self.t_end) - t) / self.period)
                if behind > 0:
                    self.k += behind
                    self.skipped += behind
                return
            self.k += 1
            sent += 1
            fid, data = self.frame()
            self.bus._inject(self, now, fid, data)

    def frame(self) -> Frame2:  # pragma: no cover - abstract
        raise NotImplementedError


class _FloodStage(GenStage):
    def frame(self) -> Frame2:
        return self.spec.id, self.spec.payload


class _ForeignStage(GenStage):
    def __init__(self, bus: FaultyBus, index: int, spec: Foreign) -> None:
        super().__init__(bus, index, spec)
        codec = bus._codec
        ids = spec.node_ids
        if ids is None:
            own = {bus.driver_node_id, codec.node_ids.get("PLANT"), codec.node_ids.get("BENCH")}
            ids = tuple(i for i in range(16) if i not in own)
        names = list(codec.messages) if spec.message == "*" else [spec.message]
        real = [(n, i) for n in names for i in ids]
        rng = random.Random(spec.seed)
        unknown = [(fid, pl.random_payload(rng)) for fid in pl.unknown_ids(codec)] if spec.unknown_ids else []
        self.cands: list[tuple[str | None, int, bytes | None]] = []
        for j in range(max(len(real), len(unknown))):
            if j < len(real):
                n, i = real[j]
                self.cands.append((n, i, None))
            if j < len(unknown):
                self.cands.append((None, unknown[j][0], unknown[j][1]))
        self.counters: dict[tuple[str, int], int] = {}
        self.j = 0

    def frame(self) -> Frame2:
        name, x, payload = self.cands[self.j % len(self.cands)]
        self.j += 1
        if name is None:
            return x, payload  # type: ignore[return-value]
        c = self.counters.get((name, x), 0)
        self.counters[(name, x)] = c + 1  # a frame count: 12-bit freshness streams need it whole
        codec = self.bus._codec
        return pl.nominal_payload(codec, name, x, c if codec.spec(name).e2e_extended else c % COUNTER_MODULO)


class _InsertStage(GenStage):
    """out_of_range / nonfinite with rate_hz: extra in-sequence frames with bad values."""

    def __init__(self, bus: FaultyBus, index: int, spec: OutOfRange | NonFinite) -> None:
        super().__init__(bus, index, spec)
        codec = bus._codec
        self.mspec = codec.spec(spec.message)
        self.targets = pl.value_targets(codec, spec.message, spec.signals,
                                        floats_only=isinstance(spec, NonFinite))
        self.own_counter = 0

    def frame(self) -> Frame2:
        bus, ms = self.bus, self.mspec
        if self.spec.node_id is not None:
            fid = ms.frame_id_for(self.spec.node_id)
        else:
            fid = bus._last_fid.get(ms.message_class, ms.frame_id)
        last = bus._last.get(fid)
        if last is not None and len(last) == ms.length:
            base = last
        else:
            base = pl.nominal_payload(bus._codec, ms.name, split_id(fid)[1], 0)[1]
        if ms.protected:
            if last is not None and len(last) == ms.length:
                counter = (ms.alive_counter(last) + 1) % COUNTER_MODULO
                bus._shift[fid] = (bus._shift.get(fid, 0) + 1) % COUNTER_MODULO
                bus._update_slow()
            else:
                counter = self.own_counter
                self.own_counter = (counter + 1) % COUNTER_MODULO
            base = pl.set_counter(ms, base, counter)
        return fid, _bad(ms, base, self.targets, self.spec)


_FRAME_STAGES: dict[type, type[FrameStage]] = {
    Drop: _DropStage, Delay: _DelayStage, Duplicate: _DuplicateStage, Reorder: _ReorderStage,
    Corrupt: _CorruptStage, OutOfRange: _ValueStage, NonFinite: _ValueStage,
}


def make_stage(bus: FaultyBus, index: int, spec: Any) -> Stage:
    """The runtime stage of frame or generator fault ``spec`` (the attack faults: :mod:`bench.faults.attacks`)."""
    if isinstance(spec, Flood):
        return _FloodStage(bus, index, spec)
    if isinstance(spec, Foreign):
        return _ForeignStage(bus, index, spec)
    if isinstance(spec, (OutOfRange, NonFinite)) and spec.rate_hz is not None:
        return _InsertStage(bus, index, spec)
    return _FRAME_STAGES[type(spec)](bus, index, spec)

