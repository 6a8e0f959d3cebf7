"""The fault validator: a ``faults:`` list (profile, JSON file or Python) to frozen fault specs.

Keys and rules per type are in :mod:`bench.faults.spec` (module doc); the attack types are validated by
:func:`bench.faults.attack_spec.parse_attack`. Errors are :class:`bench.errors.ConfigError` naming the
dotted field (``faults[2].delay_s``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Optional

from bench.errors import ConfigError, ProtocolError
from bench.faults.attack_spec import parse_attack
from bench.faults.fields import check_sender, load_codec, message, selector, window
from bench.faults.spec import (
    ATTACK_TYPES,
    CLASSIC_DLC_MAX,
    CORRUPT_HOW,
    EXTREMES,
    FAULT_TYPES,
    GENERATOR_TYPES,
    MAX_COPIES,
    MAX_DELAY_S,
    MAX_FAULTS,
    MAX_RATE_HZ,
    MAX_SEED,
    MAX_TIME_S,
    NODES,
    NONFINITE_VALUES,
    PROCESS_TYPES,
    VALUE_TYPES,
    Corrupt,
    Delay,
    Drop,
    Duplicate,
    Fault,
    Flood,
    Foreign,
    FrameFault,
    NonFinite,
    OutOfRange,
    ProcessFault,
    Reorder,
)
from bench.protocol.layout import MAX_STD_ID
from bench.validation import Ctx, Obj, join, type_name

__all__ = ["check_faults", "parse_fault", "parse_faults"]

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
        {"type": "string", "pattern": f"^\\s*([0-9a-fA-F]{{2}}\\s*){{0,{CLASSIC_DLC_MAX}}}$"},
        {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}, "maxItems": CLASSIC_DLC_MAX}]})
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
    if len(b) > CLASSIC_DLC_MAX:
        ctx.fail(path, f"at most {CLASSIC_DLC_MAX} bytes (classic CAN), got {len(b)}")
    return b


def parse_fault(ctx: Ctx, path: str, data: Any, codec: Any = None) -> Fault:
    """Validate one fault mapping at ``path`` (e.g. ``faults[2]``)."""
    if not isinstance(data, dict):
        ctx.fail(path, f"expected a fault mapping with a 'type' key, got {type_name(data)}")
    if "type" not in data:
        ctx.fail(join(path, "type"), f"missing required field; one of {', '.join(FAULT_TYPES)}")
    kind = ctx.choice(join(path, "type"), data["type"], FAULT_TYPES)
    if kind in ATTACK_TYPES:
        return parse_attack(ctx, path, data, kind, load_codec(codec))
    o = ctx.obj(path, data, _KEYS[kind])
    if kind in PROCESS_TYPES:
        target = o.choice("target", NODES)
        ts = o.number("t_start_s", 0.0, ge=0.0, le=MAX_TIME_S)
        dur = o.number("duration_s", gt=0.0, le=MAX_TIME_S) if kind == "stop_process" else None
        return ProcessFault(type=kind, target=target, t_start_s=ts, duration_s=dur)
    codec = load_codec(codec)
    ts, te = window(o)
    node = o.choice("node", NODES)
    if kind in GENERATOR_TYPES:
        return _generator_fault(ctx, o, codec, kind, ts, te, node)
    msg = message(ctx, o, codec)
    common: dict[str, Any] = dict(t_start_s=ts, t_end_s=te, node=node, message=msg)
    if kind in VALUE_TYPES:
        return _value_fault(ctx, o, codec, kind, common)
    check_sender(ctx, o, codec, node, msg)
    every_n, prob, seed = selector(ctx, o)
    common.update(every_n=every_n, probability=prob, seed=seed)
    return _frame_fault(ctx, o, codec, kind, common)


def _generator_fault(ctx: Ctx, o: Obj, codec: Any, kind: str, ts: float, te: Optional[float],
                     node: str) -> Flood | Foreign:
    rate = o.number("rate_hz", gt=0.0, le=MAX_RATE_HZ)
    if kind == "flood":
        fid = o.integer("id", 0, ge=0, le=MAX_STD_ID)
        payload = _payload(ctx, o.at("payload"), o.raw("payload")) if o.has("payload") else bytes(8)
        return Flood(t_start_s=ts, t_end_s=te, node=node, rate_hz=rate, id=fid, payload=payload)
    msg = message(ctx, o, codec)
    ids = None
    if o.has("node_ids"):
        items = ctx.sequence(o.at("node_ids"), o.raw("node_ids"), min_len=1, max_len=16)
        ids = tuple(ctx.integer(join(o.at("node_ids"), i), x, ge=0, le=15) for i, x in enumerate(items))
    unknown = o.boolean("unknown_ids", True)
    seed = o.integer("seed", 0, ge=0, le=MAX_SEED)
    return Foreign(t_start_s=ts, t_end_s=te, node=node, rate_hz=rate, message=msg, node_ids=ids,
                   unknown_ids=unknown, seed=seed)


def _value_fault(ctx: Ctx, o: Obj, codec: Any, kind: str, common: dict[str, Any]) -> OutOfRange | NonFinite:
    """``out_of_range`` / ``nonfinite``: replace mode (a selector) or insert mode (``rate_hz``)."""
    msg = common["message"]
    rate = o.number("rate_hz", None, gt=0.0, le=MAX_RATE_HZ)
    if rate is None:
        if o.has("node_id"):
            ctx.fail(o.at("node_id"), "only with rate_hz (insert mode)")
        check_sender(ctx, o, codec, common["node"], msg)
        every_n, prob, seed = selector(ctx, o)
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


def _frame_fault(ctx: Ctx, o: Obj, codec: Any, kind: str, common: dict[str, Any]) -> FrameFault:
    if kind == "drop":
        return Drop(**common)
    if kind == "delay":
        return Delay(**common, delay_s=o.number("delay_s", gt=0.0, le=MAX_DELAY_S))
    if kind == "duplicate":
        return Duplicate(**common, copies=o.integer("copies", 1, ge=1, le=MAX_COPIES))
    if kind == "reorder":
        return Reorder(**common, max_hold_s=o.number("max_hold_s", 1.0, gt=0.0, le=MAX_DELAY_S))
    msg = common["message"]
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
        dlc = o.integer("dlc", ge=0, le=CLASSIC_DLC_MAX - 1)
    return Corrupt(**common, how=how, bit=bit, dlc=dlc)


def parse_faults(ctx: Ctx | None, path: str, data: Any, codec: Any = None) -> tuple[Fault, ...]:
    """Validate a ``faults:`` list (``None``: no faults). ``ctx`` None: source ``<python>``."""
    ctx = ctx or Ctx("<python>")
    if data is None:
        return ()
    items = ctx.sequence(path, data, max_len=MAX_FAULTS)
    try:
        codec = load_codec(codec) if any(isinstance(d, dict) and d.get("type") not in PROCESS_TYPES
                                     for d in items) else codec
    except ProtocolError as exc:
        ctx.fail(path, f"cannot check faults against the DBC: {exc}")
    return tuple(parse_fault(ctx, join(path, i), d, codec) for i, d in enumerate(items))


def check_faults(faults: Sequence[Any] | Mapping[str, Any], codec: Any = None, *,
                 source: str = "<python>", path: str = "faults") -> tuple[Fault, ...]:
    """Validate faults given from Python: dataclass instances and/or plain mappings."""
    if isinstance(faults, Mapping) or isinstance(faults, (str, bytes)):
        raise ConfigError("expected a list of faults", source=source, field=path)
    raw = []
    for f in faults:
        raw.append(f.as_mapping() if hasattr(f, "as_mapping") else f)
    return parse_faults(Ctx(source), path, raw, codec)
