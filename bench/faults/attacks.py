"""Stages of the attack faults (issue 12) inside :class:`~bench.faults.FaultyBus`.

The specs and their validation are in :mod:`bench.faults.attack_spec`; :func:`make_stage` builds the
runtime stage of one. Frame stages (``control_inject``, ``replay``, ``cross_node``, ``set_signals``)
sit in the bus's send chain; the two that must see every frame of their message since arming
(the template of ``control_inject``, the history of ``replay``) keep their chain window always open
and apply their own. Time-driven ones (``clock_step``, ``foreign_unicast``) run from the bus's
service path like the generators. Every injection is logged as an :class:`~bench.faults.Injection`.
"""

from __future__ import annotations

import collections
import time
from typing import TYPE_CHECKING, Any

from bench.errors import ConfigError, ProtocolError, TransportError
from bench.faults import payloads as pl
from bench.faults.attack_spec import ClockStep, ControlFrame, ControlInject, CrossNode, ForeignUnicast, Replay, SetSignals
from bench.faults.stages import INF, Frame2, FrameStage, Stage
from bench.protocol import frames
from bench.protocol.e2e import COUNTER_MODULO
from bench.protocol.layout import COUNTER_SIGNAL, split_id

if TYPE_CHECKING:
    from bench.faults.bus import FaultyBus

__all__ = ["make_stage", "real_time", "restore_clock"]

_REAL_TIME = time.time
_REAL_TIME_NS = time.time_ns
_SEQ24 = (1 << 24) - 1


def real_time() -> float:
    """The real wall clock, whatever a ``clock_step`` did to ``time.time``."""
    return _REAL_TIME()


def restore_clock() -> None:
    """Undo any ``clock_step`` of this process (``time.time`` / ``time.time_ns`` are the real ones again)."""
    time.time = _REAL_TIME
    time.time_ns = _REAL_TIME_NS


class _AlwaysOn(FrameStage):
    """A frame stage that sees every frame of its message after arming; ``in_window`` is its own window."""

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.w_start, self.w_end = self.t_start, self.t_end
        self.t_start, self.t_end = 0.0, INF

    def in_window(self, now: float) -> bool:
        return self.w_start <= now < self.w_end


class _ControlInjectStage(_AlwaysOn):
    def __init__(self, bus: FaultyBus, index: int, spec: ControlInject) -> None:
        super().__init__(bus, index, spec)
        self.codec = bus._codec
        self.mspec = self.codec.spec("DriverControl")
        self.template: tuple[int, bytes] | None = None
        self.by_command: dict[str, tuple[int, bytes]] = {}
        self.due = sorted(((spec.t_start_s + f.after_s, i, f) for i, f in enumerate(spec.frames)),
                          key=lambda x: (x[0], x[1]))
        self.held = bool(self.due)

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if self.matches(fid) and len(data) == self.mspec.length:
            try:
                cmd = frames.parse_driver_control(self.codec, data).command
            except ProtocolError:
                return [(fid, data)]
            self.by_command[cmd] = (fid, data)
            if cmd != "OPEN_SESSION":
                self.template = (fid, data)
        return [(fid, data)]

    def next_due(self) -> float:
        return self.due[0][0] if self.due else INF

    def release(self, now: float, flush: bool = False) -> list[Frame2]:
        out: list[Frame2] = []
        while self.due and (flush or self.due[0][0] <= now):
            t, _i, f = self.due.pop(0)
            if flush:  # the bus closes: a frame not yet due is never sent late
                continue
            built = self._build(f)
            if isinstance(built, str):
                self.record(now, self.mspec.frame_id, None, (), None, command=f.command, error=built)
                continue
            fid, data, detail = built
            self.record(now, fid, None, (data,), now, **detail)
            out.append((fid, data))
        self.held = bool(self.due)
        return out

    def _build(self, f: ControlFrame) -> tuple[int, bytes, dict[str, Any]] | str:
        if f.replay:
            got = self.by_command.get(f.command)
            if got is None:
                return f"no {f.command} frame sent before: nothing to replay"
            return got[0], got[1], {"command": f.command, "replay": True}
        if self.template is None:
            return "no DriverControl frame sent before: no template"
        fid, tpl = self.template
        t = frames.parse_driver_control(self.codec, tpl)
        seq = f.seq if f.seq is not None else t.seq + f.seq_delta
        if not 0 <= seq <= _SEQ24:
            return f"Seq {seq} outside 0..{_SEQ24}"
        detail = {"command": f.command, "seq": seq, "session_delta": f.session_delta}
        if f.session_delta:
            session = (t.session + f.session_delta) & 0xFFFF
            if not session & 0xFF:  # low byte 0 is "no session": the driver never grants it
                session = (session + (1 if f.session_delta > 0 else -1)) & 0xFFFF
            _fid, data = frames.driver_control(self.codec, f.command, seq, node_id=split_id(fid)[1], session=session)
            detail["session"] = session
            return fid, data, detail
        ms = self.mspec
        new = pl.set_raw(tpl, ms.by_name["Command"], self.codec.choice_value("DriverControl", "Command", f.command))
        new = pl.set_raw(new, ms.by_name["Seq"], seq)
        new = pl.set_raw(new, ms.by_name[COUNTER_SIGNAL], seq % COUNTER_MODULO)
        detail["session"] = t.session
        return fid, pl.fix_crc(ms, new, tpl), detail  # valid in the template's context, unknown to us


class _ReplayStage(_AlwaysOn):
    def __init__(self, bus: FaultyBus, index: int, spec: Replay) -> None:
        super().__init__(bus, index, spec)
        self.history: dict[int, collections.deque[bytes]] = {}
        self.depth = max(spec.ages)
        self.j = 0

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if not self.matches(fid):
            return [(fid, data)]
        hist = self.history.get(fid)
        if hist is None:
            hist = self.history[fid] = collections.deque(maxlen=self.depth)
        out = [(fid, data)]
        if self.in_window(now) and self.select():
            age = self.spec.ages[self.j % len(self.spec.ages)]
            if len(hist) >= age:
                self.j += 1
                old = hist[-age]
                if self.spec.mode == "replace":
                    out = [(fid, old)]
                else:
                    out.append((fid, old))
                self.record(now, fid, data, tuple(d for _f, d in out), now, age=age, mode=self.spec.mode)
        hist.append(data)
        return out


class _CrossNodeStage(FrameStage):
    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        ms = self.bus._spec_of(fid)
        if not self.matches(fid) or ms is None or len(data) != ms.length or not self.select():
            return [(fid, data)]
        new = pl.rebind_node(self.bus._codec, ms.name, data, split_id(fid)[1], self.spec.node_id)
        self.record(now, fid, data, (new,), now, context_node=self.spec.node_id)
        return [(fid, new)]


class _SetSignalsStage(FrameStage):
    def __init__(self, bus: FaultyBus, index: int, spec: SetSignals) -> None:
        super().__init__(bus, index, spec)
        self.mspec = bus._codec.spec(spec.message)
        self.raws = [(self.mspec.by_name[n], pl.physical_raw(self.mspec.by_name[n], v)) for n, v in spec.values]

    def process(self, now: float, fid: int, data: bytes) -> list[Frame2]:
        if not self.matches(fid) or len(data) != self.mspec.length or not self.select():
            return [(fid, data)]
        new = data
        for sg, raw in self.raws:
            new = pl.set_raw(new, sg, raw)
        new = pl.fix_crc(self.mspec, new, data)
        self.record(now, fid, data, (new,), now, values=dict(self.spec.values))
        return [(fid, new)]


class _OneShot(Stage):
    """Runs :meth:`fire` once when the window opens (and :meth:`end` when it closes), from the service path."""

    def __init__(self, bus: FaultyBus, index: int, spec: Any) -> None:
        super().__init__(bus, index, spec)
        self.fired = self.ended = False

    def next_due(self) -> float:
        if not self.fired:
            return self.t_start
        return self.t_end if not self.ended else INF

    def generate(self, now: float, max_burst: int) -> None:
        if not self.fired and self.t_start <= now:
            self.fired = True
            if now < self.t_end:
                self.fire(now)
            else:
                self.ended = True
        if self.fired and not self.ended and now >= self.t_end:
            self.ended = True
            self.end(now)

    def fire(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def end(self, now: float) -> None:
        pass

    def close(self) -> None:
        """The bus closes."""
        if self.fired and not self.ended:
            self.ended = True
            self.end(self.t_end)


class _ClockStepStage(_OneShot):
    def fire(self, now: float) -> None:
        step = self.spec.step_s
        step_ns = int(round(step * 1e9))
        time.time = lambda: _REAL_TIME() + step  # type: ignore[assignment]
        time.time_ns = lambda: _REAL_TIME_NS() + step_ns  # type: ignore[assignment]
        self.record(now, 0, None, (), None, step_s=step, real_time_s=_REAL_TIME())

    def end(self, now: float) -> None:
        restore_clock()


class _ForeignUnicastStage(_OneShot):
    def fire(self, now: float) -> None:
        from bench.transport import send_unicast_datagram

        spec: ForeignUnicast = self.spec
        codec = self.bus._codec
        node = spec.node_id if spec.node_id is not None else self.bus.driver_node_id
        fid, data = frames.driver_control(codec, spec.command, 0, node_id=node, session=0)
        cfg = getattr(self.bus, "config", None)
        port = getattr(cfg, "port", None)
        for addr in spec.addresses:
            for _ in range(spec.copies):
                if port is None:
                    self.record(now, fid, None, (), None, address=addr, error="the bus has no UDP port")
                    continue
                try:
                    send_unicast_datagram(addr, port, fid, data)
                except (TransportError, ConfigError) as exc:
                    self.record(now, fid, None, (), None, address=addr, port=port, error=str(exc))
                    continue
                self.record(now, fid, None, (data,), now, address=addr, port=port, command=spec.command)


_STAGES: dict[type, type] = {
    ControlInject: _ControlInjectStage, Replay: _ReplayStage, CrossNode: _CrossNodeStage,
    SetSignals: _SetSignalsStage, ClockStep: _ClockStepStage, ForeignUnicast: _ForeignUnicastStage,
}


def make_stage(bus: FaultyBus, index: int, spec: Any) -> Stage | None:
    """The runtime stage of attack fault ``spec`` (None: not an attack fault). A :class:`FrameStage`
    goes in the bus's send chain; any other stage is driven by the bus's service path."""
    cls = _STAGES.get(type(spec))
    return None if cls is None else cls(bus, index, spec)
