"""``FaultyBus``: a fault injector on one node's bus path.

``FaultyBus(inner, faults, *, codec, clock=time.monotonic, t0=None, log=None, node=None, ...)`` wraps
any object with the bench's bus interface (``send(arbitration_id, data)``, ``recv(timeout_s) -> Frame |
None``, ``close()``) and is used in its place.

* Frame faults (drop, delay, duplicate, reorder, corrupt; out_of_range / nonfinite in replace mode)
  act on the SEND path, i.e. on the node's own outgoing frames, in list order: each fault sees what
  the faults before it let through, and a frame held by delay/reorder re-enters the chain after the
  holding fault when it is released. Received frames are never altered (put the fault on the sender).
* Generated traffic (flood, foreign, out_of_range / nonfinite with ``rate_hz``) is sent on ``inner``
  at its rate while its window is open.

No threads. Time advances only when the node calls ``send``, ``recv`` or ``service(now)``: each call
first releases held frames that are due and sends generated frames that are due. ``recv(timeout)``
never blocks past the next due event: it waits on ``inner.recv`` for at most the time to that event,
services it and goes on waiting until a frame arrives or ``timeout`` is over, so a loop that sits in
``recv`` (the driver's and the plant's do) needs no change. A generator sends at most ``max_burst``
frames per call (it drops the backlog after a stall, e.g. SIGSTOP, instead of bursting).

Times are seconds since ``t0`` on ``clock`` (default ``time.monotonic``, system-wide on Linux so all
processes of a run can share one ``t0``). ``t0=None``: the construction time, unless ``arm_on`` names a
message: then nothing is injected until the first frame of that message is sent or received, and
``t0`` is that instant. ``arm(t0)`` arms by hand.

Every injection is an :class:`Injection` appended to ``injections`` and passed to ``log``;
``write_log(path)`` writes them as JSON lines. With no bus fault for this node ``send``/``recv`` are
``inner``'s own bound methods (zero overhead); with faults outside their windows a send costs one
clock read and a few comparisons. Measured (CPython 3.11, null inner bus): about 0.23 us per send with
no open window, 0.5 us with a window open for another message, 1.4 us for a matching frame that
is not selected; ``tests/test_faults_bus.py`` prints the figure against the virtual bus.
"""

from __future__ import annotations

import collections
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from bench.errors import TransportError
from bench.faults import payloads as pl
from bench.faults.spec import (
    Corrupt,
    Delay,
    Drop,
    Duplicate,
    Fault,
    Flood,
    Foreign,
    NonFinite,
    OutOfRange,
    ProcessFault,
    Reorder,
    check_faults,
)
from bench.protocol.codec import Codec

__all__ = ["FaultyBus", "Injection"]

_INF = math.inf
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
class _Stage:
    """Runtime state of one fault."""

    held = False  # has frames waiting for release

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        self.bus, self.index, self.spec = bus, index, spec
        self.t_start = spec.t_start_s
        self.t_end = _INF if spec.t_end_s is None else spec.t_end_s
        self.on = False

    def edge(self, now: float) -> float:
        """Next window edge after ``now``."""
        if now < self.t_start:
            return self.t_start
        return self.t_end if now < self.t_end else _INF

    def record(self, t: float, fid: int, original: bytes | None, sent: Sequence[bytes],
               t_sent: float | None, how: str | None = None, **detail: Any) -> None:
        self.bus._record(Injection(t, self.spec.type, self.spec.node, self.bus._name(fid), fid,
                                   original, tuple(sent), t_sent, self.index, how, detail))


class _FrameStage(_Stage):
    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.classes = None if spec.message == "*" else bus._codec.spec(spec.message).message_class
        self.n = 0
        self.rng = random.Random(spec.seed)
        self.every_n = spec.every_n
        self.prob = spec.probability

    def matches(self, fid: int) -> bool:
        return self.classes is None or fid >> 4 == self.classes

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
        return _INF


class _DropStage(_FrameStage):
    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and self.select():
            self.record(now, fid, data, (), None)
            return []
        return [(fid, data)]


class _DuplicateStage(_FrameStage):
    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and self.select():
            k = 1 + self.spec.copies
            self.record(now, fid, data, (data,) * k, now, copies=self.spec.copies)
            return [(fid, data)] * k
        return [(fid, data)]


class _DelayStage(_FrameStage):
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
        return self.queue[0][0] if self.queue else _INF


class _ReorderStage(_FrameStage):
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
            return _INF
        return min(t for t, _ in self.holding.values()) + self.spec.max_hold_s


class _CorruptStage(_FrameStage):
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
            cur = data[1] & 0x0F
            if self.select():
                stale = (cur - 1) % 16 if prev is None else prev
                new = pl.set_counter(mspec, data, stale)
                self.record(now, fid, data, (new,), now, how, counter=cur, sent_counter=stale)
                data = new
            self.last_counter[fid] = data[1] & 0x0F
            return [(fid, data)]
        if how == "bad_crc":
            if not protected or not self.select():
                return [(fid, data)]
            new = bytes((data[0] ^ 0xFF,)) + data[1:]  # the sender's CRC is right: its complement is not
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


class _ValueStage(_FrameStage):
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
        entry = self.targets.get(fid >> 4)
        if entry is None or len(data) != entry[0].length or not self.select():
            return [(fid, data)]
        new = _bad(entry[0], data, entry[1], self.spec)
        self.record(now, fid, data, (new,), now, signals=[s.name for s in entry[1]])
        return [(fid, new)]


def _bad(mspec: Any, data: bytes, targets: tuple[Any, ...], spec: OutOfRange | NonFinite) -> bytes:
    if isinstance(spec, NonFinite):
        return pl.bad_value_payload(mspec, data, targets, nonfinite=spec.value)
    return pl.bad_value_payload(mspec, data, targets, extreme=spec.extreme)


class _GenStage(_Stage):
    """Generated traffic at ``rate_hz`` while the window is open."""

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.period = 1.0 / spec.rate_hz
        self.k = 0  # frames due so far (including skipped ones)
        self.skipped = 0

    def next_due(self) -> float:
        t = self.t_start + self.k * self.period
        return t if t < self.t_end else _INF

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


class _FloodStage(_GenStage):
    def frame(self) -> Frame2:
        return self.spec.id, self.spec.payload


class _ForeignStage(_GenStage):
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
        return pl.nominal_payload(codec, name, x, c if codec.spec(name).e2e_extended else c % 16)


class _InsertStage(_GenStage):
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
            base = pl.nominal_payload(bus._codec, ms.name, fid & 0xF, 0)[1]
        if ms.protected:
            if last is not None and len(last) == ms.length:
                counter = ((last[1] & 0x0F) + 1) % 16
                bus._shift[fid] = (bus._shift.get(fid, 0) + 1) % 16
                bus._update_slow()
            else:
                counter = self.own_counter
                self.own_counter = (counter + 1) % 16
            base = pl.set_counter(ms, base, counter)
        return fid, _bad(ms, base, self.targets, self.spec)


_FRAME_STAGES: dict[type, type[_FrameStage]] = {
    Drop: _DropStage, Delay: _DelayStage, Duplicate: _DuplicateStage, Reorder: _ReorderStage,
    Corrupt: _CorruptStage, OutOfRange: _ValueStage, NonFinite: _ValueStage,
}


# ------------------------------------------------------------------------------------------------
# the bus
# ------------------------------------------------------------------------------------------------
class FaultyBus:
    """Fault injector on a node's bus path (see the module doc)."""

    def __init__(
        self,
        inner: Any,
        faults: Iterable[Fault] | Sequence[dict[str, Any]],
        *,
        codec: Codec,
        clock: Callable[[], float] = time.monotonic,
        t0: float | None = None,
        log: Callable[[Injection], None] | None = None,
        node: str | None = None,
        arm_on: str | None = None,
        driver_node_id: int = 1,
        max_burst: int = 64,
    ) -> None:
        """``faults``: validated again here (dataclasses or mappings). ``node``: keep only the faults of
        that node (None: every bus fault given applies). Process faults are ignored (the orchestrator
        runs them). ``arm_on``: a message name, see the module doc. ``driver_node_id``: the axis node id
        (foreign frames avoid it). ``max_burst``: most frames a generator sends per call."""
        self._inner = inner
        self._codec = codec
        self._clock = clock
        self._log = log
        self.driver_node_id = driver_node_id
        self.max_burst = max(1, int(max_burst))
        all_faults = check_faults(list(faults), codec)
        self.faults: tuple[Fault, ...] = tuple(
            f for f in all_faults if not isinstance(f, ProcessFault) and (node is None or f.node == node))
        self.node = node
        self.injections: list[Injection] = []
        self.send_errors = 0
        self._classes = {s.message_class: s for s in codec.messages.values()}
        self._stages: list[_FrameStage] = []
        self._gens: list[_GenStage] = []
        from bench.faults import attacks  # the attack stages (issue 12) build on this module's

        for i, f in enumerate(self.faults):
            st = attacks.make_stage(self, i, f)
            if st is not None:
                (self._stages if isinstance(st, _FrameStage) else self._gens).append(st)  # type: ignore[arg-type]
            elif isinstance(f, Flood):
                self._gens.append(_FloodStage(self, i, f))
            elif isinstance(f, Foreign):
                self._gens.append(_ForeignStage(self, i, f))
            elif isinstance(f, (OutOfRange, NonFinite)) and f.rate_hz is not None:
                self._gens.append(_InsertStage(self, i, f))
            else:
                self._stages.append(_FRAME_STAGES[type(f)](self, i, f))
        # insert-mode value faults continue the node's own alive counter: track what it sends
        self._track = frozenset(codec.spec(f.message).message_class for f in self.faults
                                if isinstance(f, (OutOfRange, NonFinite)) and f.rate_hz is not None)
        self._last: dict[int, bytes] = {}
        self._last_fid: dict[int, int] = {}
        self._shift: dict[int, int] = {}
        self._all = [*self._stages, *self._gens]
        self._on: list[_FrameStage] = []
        self._on_classes: frozenset[int] | None = frozenset()
        self._next_event = _INF
        self._slow = False
        self._closed = False
        self._arm_class: int | None = None
        if arm_on is not None:
            self._arm_class = codec.spec(arm_on).message_class
        self._t0: float | None = None
        if not self._all:
            self.send = inner.send  # type: ignore[method-assign]
            self.recv = inner.recv  # type: ignore[method-assign]
        elif arm_on is None:
            self.arm(t0)

    # ---------------------------------------------------------------- arming and time
    @property
    def t0(self) -> float | None:
        return self._t0

    @property
    def armed(self) -> bool:
        return self._t0 is not None

    def arm(self, t0: float | None = None) -> None:
        """Start the fault clock: fault times are seconds since ``t0`` (default: now)."""
        if self._t0 is not None:
            return
        self._t0 = self._clock() if t0 is None else t0
        self._service(self._clock() - self._t0)

    def now(self) -> float | None:
        """Seconds since ``t0`` (None before arming)."""
        return None if self._t0 is None else self._clock() - self._t0

    def service(self, now: float | None = None) -> None:
        """Release due held frames and send due generated frames (``now``: seconds since t0)."""
        if self._t0 is None or self._closed or not self._all:
            return
        self._service(self._clock() - self._t0 if now is None else now)

    def _service(self, now: float) -> None:
        nxt = _INF
        on = []
        for s in self._stages:
            s.on = s.t_start <= now < s.t_end
            if s.on:
                on.append(s)
            nxt = min(nxt, s.edge(now))
        self._on = on
        self._on_classes = None if any(s.classes is None for s in on) else frozenset(s.classes for s in on)
        for j, s in enumerate(self._stages):
            if s.held:
                rel = s.release(now)
                if rel:
                    self._pipe(j + 1, rel, now)
        for s in self._stages:
            if s.held:
                nxt = min(nxt, s.next_due())
        for g in self._gens:
            g.generate(now, self.max_burst)
            nxt = min(nxt, g.next_due(), g.edge(now))
        self._next_event = nxt
        self._update_slow()

    def _update_slow(self) -> None:
        self._slow = bool(self._on) or bool(self._shift) or bool(self._track)

    # ---------------------------------------------------------------- the bus interface
    def send(self, arbitration_id: int, data: bytes) -> None:
        """Send one frame of this node through its faults."""
        t0 = self._t0
        if t0 is not None:
            now = self._clock() - t0
            if now >= self._next_event:
                self._service(now)
            if self._slow:
                self._send_slow(arbitration_id, bytes(data), now)
                return
        elif self._arm_class is not None and arbitration_id >> 4 == self._arm_class:
            self.arm()
            self.send(arbitration_id, data)
            return
        self._inner.send(arbitration_id, data)

    def _send_slow(self, fid: int, data: bytes, now: float) -> None:
        oc = self._on_classes
        if oc is not None and fid >> 4 not in oc and not self._shift and not self._track:
            self._inner.send(fid, data)  # no open fault window concerns this message
            return
        sh = self._shift.get(fid)
        if sh:
            ms = self._spec_of(fid)
            if ms is not None and ms.protected and len(data) == ms.length:
                data = pl.set_counter(ms, data, (data[1] & 0x0F) + sh)
        self._pipe(0, [(fid, data)], now)

    def _pipe(self, start: int, frames: list[Frame2], now: float) -> None:
        stages = self._stages
        for j in range(start, len(stages)):
            s = stages[j]
            if not s.on:
                continue
            nxt: list[Frame2] = []
            for fid, data in frames:
                nxt.extend(s.process(now, fid, data))
            if s.held and s.next_due() < self._next_event:
                self._next_event = s.next_due()
            frames = nxt
            if not frames:
                return
        for fid, data in frames:
            self._wire(fid, data)

    def _wire(self, fid: int, data: bytes) -> None:
        if self._track and fid >> 4 in self._track:
            self._last[fid] = data
            self._last_fid[fid >> 4] = fid
        self._inner.send(fid, data)

    def _inject(self, stage: _GenStage, now: float, fid: int, data: bytes) -> None:
        """Send one generated frame (a transport error is counted, not raised: it is not the node's)."""
        try:
            self._wire(fid, data)
        except TransportError as exc:
            self.send_errors += 1
            stage.record(now, fid, None, (), None, error=str(exc))
            return
        stage.record(now, fid, None, (data,), now)

    def recv(self, timeout_s: float | None) -> Any:
        """The next received frame (unchanged), or None after ``timeout_s``; services due events meanwhile."""
        clock = self._clock
        start = clock()
        deadline = None if timeout_s is None else start + max(0.0, timeout_s)
        stuck = 0
        while True:
            t_abs = clock()
            wait = None if deadline is None else max(0.0, deadline - t_abs)
            if self._t0 is not None and not self._closed:
                now = t_abs - self._t0
                if now >= self._next_event:
                    self._service(now)
                if self._next_event < _INF:
                    to_event = max(0.0, self._next_event - now)
                    wait = to_event if wait is None else min(wait, to_event)
            fr = self._inner.recv(wait)
            if fr is not None:
                if self._t0 is None and self._arm_class is not None and fr.arbitration_id >> 4 == self._arm_class:
                    self.arm()
                return fr
            t_after = clock()
            if t_after == t_abs:
                stuck += 1
            if (deadline is not None and t_after >= deadline) or (t_after == t_abs and (wait or stuck > 1)):
                # timed out, or the clock does not move (a test's fake clock): nothing more to wait for
                if self._t0 is not None and not self._closed:
                    now = t_after - self._t0
                    if now >= self._next_event:
                        self._service(now)
                return None

    def close(self) -> None:
        """Send the frames still held (logged), then close ``inner``. Idempotent."""
        if self._closed:
            return
        try:
            if self._t0 is not None:
                now = self._clock() - self._t0
                for j, s in enumerate(self._stages):
                    if s.held:
                        rel = s.release(now, flush=True)
                        if rel:
                            self._pipe(j + 1, rel, now)
        finally:
            self._closed = True
            for g in self._gens:  # one-shot attacks undo what they changed (clock_step)
                getattr(g, "close", lambda: None)()
            self._inner.close()

    def __enter__(self) -> FaultyBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getattr__(self, name: str) -> Any:
        # anything else (e.g. ``config``) is the inner bus's
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._inner, name)

    # ---------------------------------------------------------------- the log
    def _record(self, inj: Injection) -> None:
        self.injections.append(inj)
        if self._log is not None:
            self._log(inj)

    def counts(self) -> dict[str, int]:
        """Injections per fault type (a corrupt counts under ``corrupt:<how>``)."""
        out: dict[str, int] = {}
        for inj in self.injections:
            k = inj.type if inj.how is None else f"{inj.type}:{inj.how}"
            out[k] = out.get(k, 0) + 1
        return out

    def write_log(self, path: str | os.PathLike[str]) -> None:
        """Write every injection so far as JSON lines (overwrites ``path``)."""
        with open(path, "w", encoding="utf-8") as fh:
            for inj in self.injections:
                fh.write(json.dumps(inj.as_dict()) + "\n")

    # ---------------------------------------------------------------- helpers
    def _spec_of(self, fid: int) -> Any:
        return self._classes.get(fid >> 4)

    def _name(self, fid: int) -> str | None:
        s = self._classes.get(fid >> 4)
        return None if s is None else s.name


def read_log(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The JSON lines written by :meth:`FaultyBus.write_log` (``original``/``sent`` stay hex)."""
    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]

