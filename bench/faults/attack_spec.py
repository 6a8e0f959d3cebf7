"""Attack fault specifications (issue 12): frozen dataclasses and their validation.

:func:`bench.faults.parse.parse_fault` hands every type of :data:`ATTACK_TYPES` to
:func:`parse_attack`; the stages that execute them are in :mod:`bench.faults.attacks`. Errors are
:class:`bench.errors.ConfigError` naming the dotted field (``faults[0].frames[1].seq_delta``).

* ``control_inject`` (node ``bench``): DriverControl frames built from the last DriverControl the
  node sent (the *template*), sent ``after_s`` after ``t_start_s``. Each item of ``frames``:
  ``command`` (a DBC Command label) with ``seq`` (absolute) or ``seq_delta`` (template Seq + delta,
  default 0) and ``session_delta`` (0: the template's session, payload surgery with the CRC kept
  valid by :func:`~bench.protocol.e2e.crc_delta`; else a genuine frame of session template + delta,
  as a recording of another session holds); or ``replay``: a Command label, the exact bytes of the
  last frame with that command this node sent.
* ``replay`` (frame fault): a byte-identical copy of the frame sent ``ages[i]`` frames before the
  selected one (cycling through ``ages``; skipped while the history is shorter), sent right after it
  (``mode: insert``, default) or instead of it (``mode: replace``: the receiver then also loses the
  genuine frame, so a replay it takes in its place leaves its rejection counter short). The history
  covers every frame of the message since the injector was armed.
* ``cross_node`` (frame fault): each selected frame is replaced by the same payload with the CRC it
  would carry for node ``node_id`` (what that node's sender would send), on the original ID.
* ``set_signals`` (frame fault): each selected frame gets ``values`` (signal -> physical value;
  in the bit field, the DBC range is not enforced), CRC kept valid (e.g. MotorCommand Enabled=0 with
  TauM=32.767).
* ``clock_step`` (node ``driver`` or ``plant``, i.e. a child process): at ``t_start_s`` the process's
  wall clock source (``time.time`` / ``time.time_ns``) returns the real value + ``step_s``; restored
  at ``t_end_s`` or when the bus closes. Stepping the host clock itself needs root and would disturb
  every process on the machine, so only the process is moved; a reference to ``time.time`` taken
  before the step (e.g. a default argument) keeps the real clock.
* ``foreign_unicast`` (node ``bench``): at ``t_start_s``, ``copies`` python-can-format datagrams per
  address in ``addresses`` (loopback only), unicast to the bus port (each from a fresh socket, so a
  port shared with SO_REUSEPORT hands them to different receivers), carrying a genuine session-less
  DriverControl ``command`` for driver ``node_id`` (null: the run's driver). The host-local bus
  must deliver none of them.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Any, ClassVar, Optional

from bench.faults.fields import check_sender, selector, window
from bench.faults.spec import ATTACK_TYPES, MAX_DELAY_S, FrameFault, _Windowed
from bench.validation import Ctx, Obj, join, type_name

__all__ = [
    "ATTACK_TYPES", "ClockStep", "ControlFrame", "ControlInject", "CrossNode", "ForeignUnicast",
    "Replay", "SetSignals", "parse_attack",
]

MAX_INJECT_FRAMES = 32
MAX_AGE = 4096
MAX_STEP_S = 1.0e6
MAX_UNICAST_COPIES = 256
_SEQ24 = (1 << 24) - 1
REPLAY_MODES = ("insert", "replace")
_SEL = ("every_n", "probability", "seed")
_FRAME = ("type", "t_start_s", "t_end_s", "node", "message", *_SEL)
KEYS: dict[str, tuple[str, ...]] = {
    "control_inject": ("type", "t_start_s", "node", "frames"),
    "replay": (*_FRAME, "ages", "mode"),
    "cross_node": (*_FRAME, "node_id"),
    "set_signals": (*_FRAME, "values"),
    "clock_step": ("type", "t_start_s", "t_end_s", "node", "step_s"),
    "foreign_unicast": ("type", "t_start_s", "node", "command", "node_id", "addresses", "copies"),
}
_ITEM_KEYS = ("command", "seq", "seq_delta", "session_delta", "after_s", "replay")


@dataclass(frozen=True, slots=True)
class ControlFrame:
    """One frame of a ``control_inject``: built from the template, or the replay of an earlier one."""

    command: str
    after_s: float = 0.0
    seq: Optional[int] = None
    seq_delta: int = 0
    session_delta: int = 0
    replay: bool = False

    def as_mapping(self) -> dict[str, Any]:
        if self.replay:
            return {"replay": self.command, "after_s": self.after_s}
        d: dict[str, Any] = {"command": self.command, "after_s": self.after_s, "session_delta": self.session_delta}
        if self.seq is None:
            d["seq_delta"] = self.seq_delta
        else:
            d["seq"] = self.seq
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlInject(_Windowed):
    """DriverControl frames from the node's last one (see the module doc)."""

    node: str
    frames: tuple[ControlFrame, ...]
    message: ClassVar[str] = "DriverControl"
    every_n: ClassVar[int] = 1  # no selector: every scheduled frame is sent
    probability: ClassVar[Optional[float]] = None
    seed: ClassVar[int] = 0
    type: ClassVar[str] = "control_inject"

    def as_mapping(self) -> dict[str, Any]:
        return {"type": self.type, "t_start_s": self.t_start_s, "node": self.node,
                "frames": [f.as_mapping() for f in self.frames]}


@dataclass(frozen=True, slots=True, kw_only=True)
class Replay(FrameFault):
    """After each selected frame, a copy of the frame ``ages[i]`` frames older."""

    ages: tuple[int, ...]
    mode: str = "insert"
    type: ClassVar[str] = "replay"


@dataclass(frozen=True, slots=True, kw_only=True)
class CrossNode(FrameFault):
    """The selected frames re-bound to node ``node_id``'s CRC context, on the original ID."""

    node_id: int
    type: ClassVar[str] = "cross_node"


@dataclass(frozen=True, slots=True, kw_only=True)
class SetSignals(FrameFault):
    """The selected frames with ``values`` (physical), CRC kept valid."""

    values: tuple[tuple[str, float], ...]
    type: ClassVar[str] = "set_signals"

    def as_mapping(self) -> dict[str, Any]:
        d = FrameFault.as_mapping(self)
        d["values"] = dict(self.values)
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class ClockStep(_Windowed):
    """The child process's wall clock source stepped by ``step_s`` during the window."""

    node: str
    step_s: float
    type: ClassVar[str] = "clock_step"


@dataclass(frozen=True, slots=True, kw_only=True)
class ForeignUnicast(_Windowed):
    """Unicast python-can datagrams to the bus port, carrying a genuine DriverControl (see the module doc)."""

    node: str
    command: str = "ESTOP"
    node_id: Optional[int] = None
    addresses: tuple[str, ...] = ("127.0.0.1", "::1")
    copies: int = 16
    type: ClassVar[str] = "foreign_unicast"

    def as_mapping(self) -> dict[str, Any]:
        d = _Windowed.as_mapping(self)
        del d["t_end_s"]
        return d


def _commands(codec: Any) -> tuple[str, ...]:
    return tuple(codec.choices("DriverControl", "Command").values())


def _control_frame(ctx: Ctx, path: str, data: Any, codec: Any) -> ControlFrame:
    o = ctx.obj(path, data, _ITEM_KEYS)
    after = o.number("after_s", 0.0, ge=0.0, le=MAX_DELAY_S)
    if o.has("replay"):
        for k in ("command", "seq", "seq_delta", "session_delta"):
            if o.has(k):
                ctx.fail(o.at(k), "not with replay (the replayed frame is sent as it was)")
        return ControlFrame(command=o.choice("replay", _commands(codec)), after_s=after, replay=True)
    cmd = o.choice("command", _commands(codec))
    if o.has("seq") and o.has("seq_delta"):
        ctx.fail(o.at("seq_delta"), "give either seq or seq_delta, not both")
    seq = o.integer("seq", None, ge=0, le=_SEQ24)
    delta = o.integer("seq_delta", 0, ge=-_SEQ24, le=_SEQ24)
    sdelta = o.integer("session_delta", 0, ge=-0xFFFF, le=0xFFFF)
    return ControlFrame(command=cmd, after_s=after, seq=seq, seq_delta=delta, session_delta=sdelta)


def _node(ctx: Ctx, o: Obj, allowed: tuple[str, ...], why: str) -> str:
    node = o.string("node")
    if node not in allowed:
        ctx.fail(o.at("node"), f"must be {' or '.join(allowed)} ({why}); got {node!r}")
    return node


def _frame_common(ctx: Ctx, o: Obj, codec: Any, *, protected: bool) -> dict[str, Any]:
    ts, te = window(o)
    node = o.choice("node", ("plant", "driver", "bench"))
    msg = o.string("message", nonempty=True)
    if msg not in codec.messages:
        ctx.fail(o.at("message"), f"unknown message {msg!r}; the DBC has {', '.join(codec.messages)}")
    if protected and not codec.spec(msg).protected:
        ctx.fail(o.at("message"), f"{msg} is not E2E protected (no CRC / alive counter)")
    check_sender(ctx, o, codec, node, msg)
    every_n, prob, seed = selector(ctx, o)
    return dict(t_start_s=ts, t_end_s=te, node=node, message=msg, every_n=every_n, probability=prob, seed=seed)


def _values(ctx: Ctx, o: Obj, codec: Any, msg: str) -> tuple[tuple[str, float], ...]:
    raw = o.raw("values")
    path = o.at("values")
    ctx.shape(path, {"type": "object", "minProperties": 1, "additionalProperties": {"type": "number"}})
    if not isinstance(raw, dict) or not raw:
        ctx.fail(path, f"expected a non-empty mapping signal -> value, got {type_name(raw)}")
    spec = codec.spec(msg)
    out = []
    for name, v in raw.items():
        p = join(path, str(name))
        sg = spec.by_name.get(name) if isinstance(name, str) else None
        if sg is None or (spec.protected and name in ("CRC", "AliveCounter")):
            ctx.fail(p, f"{msg} has no value signal {name!r}")
        x = ctx.number(p, v)
        if not sg.is_float:
            r = round((x - sg.offset) / sg.scale)
            lo, hi = (-(1 << (sg.length - 1)), (1 << (sg.length - 1)) - 1) if sg.is_signed else (0, (1 << sg.length) - 1)
            if not lo <= r <= hi:
                ctx.fail(p, f"{x:g} does not fit the {sg.length}-bit field of {msg}.{name}")
        elif abs(x) > 3.4028234e38:
            ctx.fail(p, f"{x:g} exceeds the float32 range")
        out.append((name, x))
    return tuple(out)


def _addresses(ctx: Ctx, o: Obj) -> tuple[str, ...]:
    if not o.has("addresses"):
        return ("127.0.0.1", "::1")
    items = ctx.sequence(o.at("addresses"), o.raw("addresses"), min_len=1, max_len=8)
    out = []
    for i, a in enumerate(items):
        p = join(o.at("addresses"), i)
        ctx.string(p, a, nonempty=True)
        try:
            ip = ipaddress.ip_address(a)
        except ValueError:
            ctx.fail(p, f"{a!r} is not an IP address literal")
        if not ip.is_loopback:
            ctx.fail(p, f"{a} is not a loopback address: injected datagrams never leave this host")
        out.append(str(ip))
    return tuple(out)


def parse_attack(ctx: Ctx, path: str, data: dict[str, Any], kind: str, codec: Any) -> Any:
    """Validate one attack fault mapping (``kind`` in :data:`ATTACK_TYPES`) at ``path``."""
    o = ctx.obj(path, data, KEYS[kind])
    if kind == "control_inject":
        ts, _ = window(o, end=False)
        node = _node(ctx, o, ("bench",), "DriverControl is sent by the bench")
        items = ctx.sequence(o.at("frames"), o.raw("frames"), min_len=1, max_len=MAX_INJECT_FRAMES)
        fr = tuple(_control_frame(ctx, join(o.at("frames"), i), d, codec) for i, d in enumerate(items))
        return ControlInject(t_start_s=ts, node=node, frames=fr)
    if kind == "clock_step":
        ts, te = window(o)
        node = _node(ctx, o, ("driver", "plant"), "a child process; the bench's clock dates the recording")
        step = o.number("step_s", ge=-MAX_STEP_S, le=MAX_STEP_S)
        if step == 0.0:
            ctx.fail(o.at("step_s"), "must not be 0")
        return ClockStep(t_start_s=ts, t_end_s=te, node=node, step_s=step)
    if kind == "foreign_unicast":
        ts, _ = window(o, end=False)
        node = _node(ctx, o, ("bench",), "the bench's injector knows the bus port")
        cmd = o.choice("command", _commands(codec), "ESTOP")
        nid = o.integer("node_id", None, ge=0, le=15)
        return ForeignUnicast(t_start_s=ts, node=node, command=cmd, node_id=nid, addresses=_addresses(ctx, o),
                              copies=o.integer("copies", 16, ge=1, le=MAX_UNICAST_COPIES))
    common = _frame_common(ctx, o, codec, protected=kind != "set_signals")
    if kind == "replay":
        items = ctx.sequence(o.at("ages"), o.raw("ages"), min_len=1, max_len=64)
        ages = tuple(ctx.integer(join(o.at("ages"), i), a, ge=1, le=MAX_AGE) for i, a in enumerate(items))
        return Replay(**common, ages=ages, mode=o.choice("mode", REPLAY_MODES, "insert"))
    if kind == "cross_node":
        return CrossNode(**common, node_id=o.integer("node_id", ge=0, le=15))
    return SetSignals(**common, values=_values(ctx, o, codec, common["message"]))


assert set(KEYS) == set(ATTACK_TYPES)
