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

The stages (one per fault) are in :mod:`bench.faults.stages` (attacks: :mod:`bench.faults.attacks`).
Every injection is an :class:`~bench.faults.stages.Injection` appended to ``injections`` and passed to ``log``;
``write_log(path)`` writes them as JSON lines. With no bus fault for this node ``send``/``recv`` are
``inner``'s own bound methods (zero overhead); with faults outside their windows a send costs one
clock read and a few comparisons. Measured (CPython 3.11, null inner bus): about 0.23 us per send with
no open window, 0.5 us with a window open for another message, 1.4 us for a matching frame that
is not selected; ``tests/test_faults_bus.py`` prints the figure against the virtual bus.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from bench.errors import TransportError
from bench.faults import attacks
from bench.faults import payloads as pl
from bench.faults.parse import check_faults
from bench.faults.spec import Fault, NonFinite, OutOfRange, ProcessFault
from bench.faults.stages import INF, Frame2, FrameStage, GenStage, Injection, make_stage
from bench.protocol.codec import Codec
from bench.protocol.layout import NODE_BITS

__all__ = ["FaultyBus", "Injection", "read_log"]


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
        self._stages: list[FrameStage] = []
        self._gens: list[GenStage] = []
        for i, f in enumerate(self.faults):
            st = attacks.make_stage(self, i, f) or make_stage(self, i, f)
            (self._stages if isinstance(st, FrameStage) else self._gens).append(st)  # type: ignore[arg-type]
        # insert-mode value faults continue the node's own alive counter: track what it sends
        self._track = frozenset(codec.spec(f.message).message_class for f in self.faults
                                if isinstance(f, (OutOfRange, NonFinite)) and f.rate_hz is not None)
        self._last: dict[int, bytes] = {}
        self._last_fid: dict[int, int] = {}
        self._shift: dict[int, int] = {}
        self._all = [*self._stages, *self._gens]
        self._on: list[FrameStage] = []
        self._on_classes: frozenset[int] | None = frozenset()
        self._next_event = INF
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
        nxt = INF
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
        elif self._arm_class is not None and arbitration_id >> NODE_BITS == self._arm_class:
            self.arm()
            self.send(arbitration_id, data)
            return
        self._inner.send(arbitration_id, data)

    def _send_slow(self, fid: int, data: bytes, now: float) -> None:
        oc = self._on_classes
        if oc is not None and fid >> NODE_BITS not in oc and not self._shift and not self._track:
            self._inner.send(fid, data)  # no open fault window concerns this message
            return
        sh = self._shift.get(fid)
        if sh:
            ms = self._spec_of(fid)
            if ms is not None and ms.protected and len(data) == ms.length:
                data = pl.set_counter(ms, data, ms.alive_counter(data) + sh)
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
        if self._track and fid >> NODE_BITS in self._track:
            self._last[fid] = data
            self._last_fid[fid >> NODE_BITS] = fid
        self._inner.send(fid, data)

    def _inject(self, stage: GenStage, now: float, fid: int, data: bytes) -> None:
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
                if self._next_event < INF:
                    to_event = max(0.0, self._next_event - now)
                    wait = to_event if wait is None else min(wait, to_event)
            fr = self._inner.recv(wait)
            if fr is not None:
                if self._t0 is None and self._arm_class is not None and fr.arbitration_id >> NODE_BITS == self._arm_class:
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
        return self._classes.get(fid >> NODE_BITS)

    def _name(self, fid: int) -> str | None:
        s = self._classes.get(fid >> NODE_BITS)
        return None if s is None else s.name


def read_log(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The JSON lines written by :meth:`FaultyBus.write_log` (``original``/``sent`` stay hex)."""
    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]

