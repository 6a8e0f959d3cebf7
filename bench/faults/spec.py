"""Fault specifications: what to inject, where, when (frozen dataclasses, validated).

A fault list comes from a profile's ``faults:`` section, a JSON faults file
(:func:`bench.faults.load_faults_file`) or Python (``parse_faults([{...}, ...])`` or the dataclasses
themselves, checked by :func:`check_faults`). Validation errors are
:class:`bench.errors.ConfigError` naming the dotted field (``faults[2].delay_s``), exactly like the
rest of the profile loader. Message names, senders and signal names are checked against the DBC.

Common keys (every type except the process faults):

* ``type``: one of :data:`FAULT_TYPES`;
* ``t_start_s`` (default 0) and ``t_end_s`` (null: to the end): the window, seconds since the
  injector's ``t0``; a fault acts on frames sent at ``t_start_s <= t < t_end_s``;
* ``node``: ``plant``, ``driver`` or ``bench``: the node whose bus path the injector sits on; for frame
  faults that is the sender of the targeted frames (checked against the DBC's senders).

Frame faults (``drop``, ``delay``, ``duplicate``, ``reorder``, ``corrupt``, and ``out_of_range`` /
``nonfinite`` without ``rate_hz``) act on the node's outgoing frames of ``message`` (a DBC message
name, any node id; ``"*"``: every frame) and take a selector: ``every_n`` (int >= 1, default 1: every
matching frame; n: the n-th, 2n-th, ... matching frame in the window) or ``probability`` (0..1,
drawn from ``random.Random(seed)``; ``seed`` default 0). Giving both is an error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Optional, Union

from bench.errors import ConfigError, ProtocolError
from bench.validation import Ctx, FieldBound, Obj, join, type_name

if TYPE_CHECKING:
    from bench.faults.attack_spec import ClockStep, ControlInject, CrossNode, ForeignUnicast, Replay, SetSignals

__all__ = [
    "ATTACK_TYPES", "CORRUPT_HOW", "EXTREMES", "FAULT_TYPES", "FRAME_TYPES", "GENERATOR_TYPES", "NODES",
    "NONFINITE_VALUES", "PROCESS_TYPES", "VALUE_TYPES",
    "Corrupt", "Delay", "Drop", "Duplicate", "Fault", "Flood", "Foreign", "FrameFault", "NonFinite",
    "OutOfRange", "ProcessFault", "Reorder",
    "check_faults", "fault_to_dict", "faults_for_node", "faults_to_list", "parse_fault",
    "parse_faults", "process_faults",
]

NODES: tuple[str, ...] = ("plant", "driver", "bench")
#: DBC node (``BU_``) name of each injector node.
NODE_DBC: dict[str, str] = {"plant": "PLANT", "driver": "DRIVER", "bench": "BENCH"}
FRAME_TYPES: tuple[str, ...] = ("drop", "delay", "duplicate", "reorder", "corrupt")
VALUE_TYPES: tuple[str, ...] = ("out_of_range", "nonfinite")
GENERATOR_TYPES: tuple[str, ...] = ("flood", "foreign")
PROCESS_TYPES: tuple[str, ...] = ("stop_process", "kill_process")
#: the attacks of issue 12: specs in :mod:`bench.faults.attack_spec`, stages in :mod:`bench.faults.attacks`
ATTACK_TYPES: tuple[str, ...] = ("control_inject", "replay", "cross_node", "set_signals", "clock_step",
                                 "foreign_unicast")
FAULT_TYPES: tuple[str, ...] = FRAME_TYPES + VALUE_TYPES + GENERATOR_TYPES + PROCESS_TYPES + ATTACK_TYPES
CORRUPT_HOW: tuple[str, ...] = ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")
#: ``out_of_range.extreme``: ``max``/``min`` are the DBC range's raw limits (the frame decodes, only
#: a value check catches it); ``field_max``/``field_min`` the bit field's (may be outside the DBC
#: range, so decode itself refuses). Float32 signals: +-float32 max for all four.
EXTREMES: tuple[str, ...] = ("max", "min", "field_max", "field_min")
NONFINITE_VALUES: tuple[str, ...] = ("nan", "inf", "-inf")

MAX_TIME_S = 1.0e6
MAX_DELAY_S = 10.0
MAX_COPIES = 16
MAX_RATE_HZ = 100000.0
MAX_FAULTS = 256
_MAX_SEED = 2**63 - 1
_CLASSIC_DLC_MAX = 8


# ------------------------------------------------------------------------------------------------
# dataclasses
# ------------------------------------------------------------------------------------------------
def _plain(v: Any) -> Any:
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).hex()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True, slots=True, kw_only=True)
class _Windowed:
    t_start_s: float = 0.0
    t_end_s: Optional[float] = None  # null: to the end of the run

    def in_window(self, t_s: float) -> bool:
        return self.t_start_s <= t_s and (self.t_end_s is None or t_s < self.t_end_s)

    def as_mapping(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type}  # type: ignore[attr-defined]
        for f in dataclasses.fields(self):
            d[f.name] = _plain(getattr(self, f.name))
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameFault(_Windowed):
    """Base of the faults that act on the node's own outgoing frames (selector: every_n / probability)."""

    node: str
    message: str = "*"
    every_n: int = 1
    probability: Optional[float] = None
    seed: int = 0

    def as_mapping(self) -> dict[str, Any]:
        d = _Windowed.as_mapping(self)
        if self.probability is None:
            del d["probability"]
        else:
            del d["every_n"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class Drop(FrameFault):
    """The selected frames never reach the bus."""

    type: ClassVar[str] = "drop"


@dataclass(frozen=True, slots=True, kw_only=True)
class Delay(FrameFault):
    """The selected frames are held for ``delay_s`` and then sent (frames not selected overtake them)."""

    delay_s: float
    type: ClassVar[str] = "delay"


@dataclass(frozen=True, slots=True, kw_only=True)
class Duplicate(FrameFault):
    """Each selected frame is sent ``1 + copies`` times, back to back, byte-identical."""

    copies: int = 1
    type: ClassVar[str] = "duplicate"


@dataclass(frozen=True, slots=True, kw_only=True)
class Reorder(FrameFault):
    """A selected frame is held and sent right after the next frame with the same arbitration id
    (or after ``max_hold_s`` if none comes). The releasing frame is never itself selected."""

    max_hold_s: float = 1.0
    type: ClassVar[str] = "reorder"


@dataclass(frozen=True, slots=True, kw_only=True)
class Corrupt(FrameFault):
    """Corrupts the selected frames.

    ``how``: ``bit_flip`` (``bit`` 0..63, null: a seeded random bit; taken modulo the frame's bits),
    ``wrong_dlc`` (``dlc`` 0..7: truncated, the missing bytes are gone), ``stale_counter`` (the alive
    counter of the previous frame of the same id sent by this injector, CRC recomputed: only the
    counter is wrong), ``bad_crc`` (byte 0 = correct CRC xor 0xFF). ``stale_counter`` and ``bad_crc``
    only touch E2E protected messages.
    """

    how: str
    bit: Optional[int] = None
    dlc: Optional[int] = None
    type: ClassVar[str] = "corrupt"

    def as_mapping(self) -> dict[str, Any]:
        d = FrameFault.as_mapping(self)
        if self.how != "bit_flip":
            del d["bit"]
        if self.how != "wrong_dlc":
            del d["dlc"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class _ValueFault(FrameFault):
    """Shared by out_of_range / nonfinite.

    ``rate_hz`` null: replace mode, the selected outgoing frames of ``message`` get the bad values
    (their own alive counter kept, CRC recomputed). ``rate_hz`` set: insert mode, extra frames of
    ``message`` (a single message) at that rate, counter = the next one of the node's own stream of
    that id (its later genuine frames are renumbered so the stream stays in sequence), CRC valid;
    ``node_id`` sets their id's node id (default: the id this node last sent the message with, else the
    DBC's). Either way only a value check can catch them.
    """

    signals: Optional[tuple[str, ...]] = None  # null: all value signals (nonfinite: all float32 ones)
    rate_hz: Optional[float] = None
    node_id: Optional[int] = None

    def as_mapping(self) -> dict[str, Any]:
        d = FrameFault.as_mapping(self)
        if self.rate_hz is not None:
            for k in ("every_n", "probability", "seed"):
                d.pop(k, None)
        else:
            del d["rate_hz"]
            del d["node_id"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class OutOfRange(_ValueFault):
    """Signals at their extreme raw value (see :data:`EXTREMES`); e.g. TorqueSetpoint TauD = 32.767 N m."""

    extreme: str = "max"
    type: ClassVar[str] = "out_of_range"


@dataclass(frozen=True, slots=True, kw_only=True)
class NonFinite(_ValueFault):
    """Float32 signals set to NaN / inf / -inf (e.g. ParamSet Value = NaN)."""

    value: str = "nan"
    type: ClassVar[str] = "nonfinite"


@dataclass(frozen=True, slots=True, kw_only=True)
class Flood(_Windowed):
    """A babbling node: frame ``id`` with ``payload`` (0..8 bytes) at ``rate_hz`` from ``node``'s bus."""

    node: str
    rate_hz: float
    id: int = 0
    payload: bytes = bytes(8)
    type: ClassVar[str] = "flood"


@dataclass(frozen=True, slots=True, kw_only=True)
class Foreign(_Windowed):
    """Frames that are not ours, at ``rate_hz`` (round robin): valid frames (good CRC, counting alive
    counter) of the real message(s) ``message`` under other node ids (``node_ids``; null: every id
    that is not the driver's, the plant's or the bench's), interleaved with frames of unknown IDs
    (message classes absent from the DBC, seeded random payloads) when ``unknown_ids``."""

    node: str
    rate_hz: float
    message: str = "*"
    node_ids: Optional[tuple[int, ...]] = None
    unknown_ids: bool = True
    seed: int = 0
    type: ClassVar[str] = "foreign"


@dataclass(frozen=True, slots=True, kw_only=True)
class ProcessFault:
    """``stop_process`` (SIGSTOP, SIGCONT after ``duration_s``) or ``kill_process`` (SIGKILL) of
    ``target`` at ``t_start_s``. Executed by the orchestrator; :class:`FaultyBus` ignores them."""

    type: str
    target: str
    t_start_s: float = 0.0
    duration_s: Optional[float] = None  # stop_process only

    def as_mapping(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type, "target": self.target, "t_start_s": self.t_start_s}
        if self.type == "stop_process":
            d["duration_s"] = self.duration_s
        return d


Fault = Union[Drop, Delay, Duplicate, Reorder, Corrupt, OutOfRange, NonFinite, Flood, Foreign, ProcessFault,
              "ControlInject", "Replay", "CrossNode", "SetSignals", "ClockStep", "ForeignUnicast"]


# ------------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------------
_WINDOW = ("t_start_s", "t_end_s")
_SELECTOR = ("every_n", "probability", "seed")
_FRAME_COMMON = ("type", *_WINDOW, "node", "message", *_SELECTOR)
_KEYS: dict[str, tuple[str, ...]] = {
    "drop": _FRAME_COMMON,
    "delay": (*_FRAME_COMMON, "delay_s"),
    "duplicate": (*_FRAME_COMMON, "copies"),
    "reorder": (*_FRAME_COMMON, "max_hold_s"),
    "corrupt": (*_FRAME_COMMON, "how", "bit", "dlc"),
    "out_of_range": (*_FRAME_COMMON, "signals", "extreme", "rate_hz", "node_id"),
    "nonfinite": (*_FRAME_COMMON, "signals", "value", "rate_hz", "node_id"),
    "flood": ("type", *_WINDOW, "node", "rate_hz", "id", "payload"),
    "foreign": ("type", *_WINDOW, "node", "rate_hz", "message", "node_ids", "unknown_ids", "seed"),
    "stop_process": ("type", "target", "t_start_s", "duration_s"),
    "kill_process": ("type", "target", "t_start_s"),
}


def _codec(codec: Any) -> Any:
    if codec is not None:
        return codec
    from bench.protocol.codec import Codec

    return Codec.load()


def _window(o: Obj) -> tuple[float, Optional[float]]:
    ts = o.number("t_start_s", 0.0, ge=0.0, le=MAX_TIME_S)
    te = o.number("t_end_s", None, gt=FieldBound(ts), le=MAX_TIME_S)
    return ts, te


def _message(ctx: Ctx, o: Obj, codec: Any) -> str:
    msg = o.string("message", "*", nonempty=True)
    if msg == "*":
        return msg
    if msg not in codec.messages:
        ctx.fail(o.at("message"), f"unknown message {msg!r}; the DBC has {', '.join(codec.messages)} (or '*')")
    return msg


def _check_sender(ctx: Ctx, o: Obj, codec: Any, node: str, msg: str) -> None:
    if msg == "*":
        return
    senders = codec.spec(msg).senders
    if NODE_DBC[node] not in senders:
        ctx.fail(o.at("node"), f"{msg} is sent by {', '.join(senders) or 'no node'}, not by {NODE_DBC[node]}: "
                               f"a fault on the {node}'s send path never sees it")


def _selector(ctx: Ctx, o: Obj) -> tuple[int, Optional[float], int]:
    seed = o.integer("seed", 0, ge=0, le=_MAX_SEED)
    prob = o.number("probability", None, ge=0.0, le=1.0)
    if prob is not None and "every_n" in o.data and o.data["every_n"] is not None:
        ctx.fail(o.at("every_n"), "give either every_n or probability, not both")
    every_n = o.integer("every_n", 1, ge=1, le=2**31)
    return every_n, prob, seed


def _signals(ctx: Ctx, o: Obj, codec: Any, msg: str, *, floats_only: bool) -> Optional[tuple[str, ...]]:
    raw = o.raw("signals", None)
    if raw is None:
        if msg != "*" and floats_only and not any(s.is_float for s in codec.spec(msg).signals):
            ctx.fail(o.at("message"), f"{msg} has no float32 signal, so it cannot carry NaN/inf "
                                      "(use out_of_range for integer signals)")
        if msg != "*" and not floats_only and not _value_signals(codec, msg):
            ctx.fail(o.at("message"), f"{msg} has no value signal")
        return None
    if msg == "*":
        ctx.fail(o.at("signals"), "needs a specific message, not '*'")
    items = ctx.sequence(o.at("signals"), raw, min_len=1, max_len=64)
    spec = codec.spec(msg)
    allowed = {s.name: s for s in _value_signals(codec, msg)}
    out = []
    for i, s in enumerate(items):
        p = join(o.at("signals"), i)
        ctx.string(p, s, nonempty=True)
        if s not in allowed:
            ctx.fail(p, f"{msg} has no value signal {s!r}; one of {', '.join(allowed) or '(none)'}"
                        + (" (CRC and AliveCounter are not values)" if spec.protected else ""))
        if floats_only and not allowed[s].is_float:
            ctx.fail(p, f"{msg}.{s} is not a float32 signal, so it cannot carry NaN/inf")
        if s in out:
            ctx.fail(p, f"signal {s!r} listed twice")
        out.append(s)
    return tuple(out)


def _value_signals(codec: Any, msg: str) -> list[Any]:
    spec = codec.spec(msg)
    skip = ("CRC", "AliveCounter") if spec.protected else ()
    return [s for s in spec.signals if s.name not in skip]


def _payload(ctx: Ctx, path: str, v: Any) -> bytes:
    ctx.shape(path, {"anyOf": [
        {"type": "string", "pattern": f"^\\s*([0-9a-fA-F]{{2}}\\s*){{0,{_CLASSIC_DLC_MAX}}}$"},
        {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}, "maxItems": _CLASSIC_DLC_MAX}]})
    if isinstance(v, str):
        try:
            b = bytes.fromhex(v)
        except ValueError:
            ctx.fail(path, f"expected hex bytes like '00ff10', got {v!r}")
    elif isinstance(v, list):
        for i, x in enumerate(v):
            ctx.integer(join(path, i), x, ge=0, le=255)
        b = bytes(v)
    else:
        ctx.fail(path, f"expected a hex string or a list of byte values, got {type_name(v)}")
    if len(b) > _CLASSIC_DLC_MAX:
        ctx.fail(path, f"at most {_CLASSIC_DLC_MAX} bytes (classic CAN), got {len(b)}")
    return b


def parse_fault(ctx: Ctx, path: str, data: Any, codec: Any = None) -> Fault:
    """Validate one fault mapping at ``path`` (e.g. ``faults[2]``)."""
    if not isinstance(data, dict):
        ctx.fail(path, f"expected a fault mapping with a 'type' key, got {type_name(data)}")
    if "type" not in data:
        ctx.fail(join(path, "type"), f"missing required field; one of {', '.join(FAULT_TYPES)}")
    kind = ctx.choice(join(path, "type"), data["type"], FAULT_TYPES)
    if kind in ATTACK_TYPES:
        from bench.faults.attack_spec import parse_attack

        return parse_attack(ctx, path, data, kind, _codec(codec))
    o = ctx.obj(path, data, _KEYS[kind])
    if kind in PROCESS_TYPES:
        target = o.choice("target", NODES)
        ts = o.number("t_start_s", 0.0, ge=0.0, le=MAX_TIME_S)
        dur = o.number("duration_s", gt=0.0, le=MAX_TIME_S) if kind == "stop_process" else None
        return ProcessFault(type=kind, target=target, t_start_s=ts, duration_s=dur)
    codec = _codec(codec)
    ts, te = _window(o)
    node = o.choice("node", NODES)
    if kind == "flood":
        rate = o.number("rate_hz", gt=0.0, le=MAX_RATE_HZ)
        fid = o.integer("id", 0, ge=0, le=0x7FF)
        payload = _payload(ctx, o.at("payload"), o.raw("payload")) if o.has("payload") else bytes(8)
        return Flood(t_start_s=ts, t_end_s=te, node=node, rate_hz=rate, id=fid, payload=payload)
    if kind == "foreign":
        rate = o.number("rate_hz", gt=0.0, le=MAX_RATE_HZ)
        msg = _message(ctx, o, codec)
        ids = None
        if o.has("node_ids"):
            items = ctx.sequence(o.at("node_ids"), o.raw("node_ids"), min_len=1, max_len=16)
            ids = tuple(ctx.integer(join(o.at("node_ids"), i), x, ge=0, le=15) for i, x in enumerate(items))
        unknown = o.boolean("unknown_ids", True)
        seed = o.integer("seed", 0, ge=0, le=_MAX_SEED)
        return Foreign(t_start_s=ts, t_end_s=te, node=node, rate_hz=rate, message=msg, node_ids=ids,
                       unknown_ids=unknown, seed=seed)
    msg = _message(ctx, o, codec)
    common: dict[str, Any] = dict(t_start_s=ts, t_end_s=te, node=node, message=msg)
    if kind in VALUE_TYPES:
        rate = o.number("rate_hz", None, gt=0.0, le=MAX_RATE_HZ)
        if rate is None:
            if o.has("node_id"):
                ctx.fail(o.at("node_id"), "only with rate_hz (insert mode)")
            _check_sender(ctx, o, codec, node, msg)
            every_n, prob, seed = _selector(ctx, o)
            common.update(every_n=every_n, probability=prob, seed=seed)
        else:
            if msg == "*":
                ctx.fail(o.at("message"), "insert mode (rate_hz) needs one DBC message name, not '*'")
            for k in _SELECTOR:
                if k in o.data:
                    ctx.fail(o.at(k), "the selector only applies without rate_hz (replace mode)")
            common.update(rate_hz=rate, node_id=o.integer("node_id", None, ge=0, le=15))
        floats = kind == "nonfinite"
        sigs = _signals(ctx, o, codec, msg, floats_only=floats)
        if floats:
            return NonFinite(**common, signals=sigs, value=o.choice("value", NONFINITE_VALUES, "nan"))
        return OutOfRange(**common, signals=sigs, extreme=o.choice("extreme", EXTREMES, "max"))
    _check_sender(ctx, o, codec, node, msg)
    every_n, prob, seed = _selector(ctx, o)
    common.update(every_n=every_n, probability=prob, seed=seed)
    if kind == "drop":
        return Drop(**common)
    if kind == "delay":
        return Delay(**common, delay_s=o.number("delay_s", gt=0.0, le=MAX_DELAY_S))
    if kind == "duplicate":
        return Duplicate(**common, copies=o.integer("copies", 1, ge=1, le=MAX_COPIES))
    if kind == "reorder":
        return Reorder(**common, max_hold_s=o.number("max_hold_s", 1.0, gt=0.0, le=MAX_DELAY_S))
    how = o.choice("how", CORRUPT_HOW)
    if how != "bit_flip" and o.has("bit"):
        ctx.fail(o.at("bit"), "only with how: bit_flip")
    if how != "wrong_dlc" and o.has("dlc"):
        ctx.fail(o.at("dlc"), "only with how: wrong_dlc")
    if how in ("stale_counter", "bad_crc") and msg != "*" and not codec.spec(msg).protected:
        ctx.fail(o.at("message"), f"{msg} is not E2E protected (no CRC / alive counter), so {how} "
                                  "cannot apply to it")
    bit = o.integer("bit", None, ge=0, le=63) if how == "bit_flip" else None
    dlc = None
    if how == "wrong_dlc":
        dlc = o.integer("dlc", ge=0, le=_CLASSIC_DLC_MAX - 1)
    return Corrupt(**common, how=how, bit=bit, dlc=dlc)


def parse_faults(ctx: Ctx | None, path: str, data: Any, codec: Any = None) -> tuple[Fault, ...]:
    """Validate a ``faults:`` list (``None``: no faults). ``ctx`` None: source ``<python>``."""
    ctx = ctx or Ctx("<python>")
    if data is None:
        return ()
    items = ctx.sequence(path, data, max_len=MAX_FAULTS)
    try:
        codec = _codec(codec) if any(isinstance(d, dict) and d.get("type") not in PROCESS_TYPES
                                     for d in items) else codec
    except ProtocolError as exc:
        ctx.fail(path, f"cannot check faults against the DBC: {exc}")
    return tuple(parse_fault(ctx, join(path, i), d, codec) for i, d in enumerate(items))


def fault_to_dict(f: Fault) -> dict[str, Any]:
    """Plain JSON/YAML-able mapping that parses back to an equal fault."""
    return f.as_mapping()


def faults_to_list(faults: Iterable[Fault]) -> list[dict[str, Any]]:
    return [fault_to_dict(f) for f in faults]


def check_faults(faults: Sequence[Any] | Mapping[str, Any], codec: Any = None, *,
                 source: str = "<python>", path: str = "faults") -> tuple[Fault, ...]:
    """Validate faults given from Python: dataclass instances and/or plain mappings."""
    if isinstance(faults, Mapping) or isinstance(faults, (str, bytes)):
        raise ConfigError("expected a list of faults", source=source, field=path)
    raw = []
    for f in faults:
        raw.append(f.as_mapping() if hasattr(f, "as_mapping") else f)
    return parse_faults(Ctx(source), path, raw, codec)


def process_faults(faults: Iterable[Fault]) -> tuple[ProcessFault, ...]:
    """The faults the orchestrator executes (SIGSTOP / SIGKILL), in start-time order."""
    return tuple(sorted((f for f in faults if isinstance(f, ProcessFault)), key=lambda f: f.t_start_s))


def faults_for_node(faults: Iterable[Fault], node: str) -> tuple[Fault, ...]:
    """The bus faults (frame, value and generator faults) whose injector sits on ``node``."""
    if node not in NODES:
        raise ConfigError(f"node must be one of {', '.join(NODES)}, got {node!r}", field="node")
    return tuple(f for f in faults if not isinstance(f, ProcessFault) and f.node == node)
