"""Field readers shared by the frame-fault validator (:mod:`bench.faults.parse`) and the attack validator
(:mod:`bench.faults.attack_spec`): the window, the message, its sender, the frame selector."""

from __future__ import annotations

from typing import Any, Optional

from bench.faults.spec import MAX_SEED, MAX_TIME_S, NODE_DBC
from bench.protocol.codec import Codec
from bench.validation import Ctx, FieldBound, Obj

__all__ = ["check_sender", "load_codec", "message", "selector", "window"]


def load_codec(codec: Any) -> Any:
    """``codec``, or the shipped DBC's codec when None."""
    return codec if codec is not None else Codec.load()


def window(o: Obj, end: bool = True) -> tuple[float, Optional[float]]:
    """``t_start_s`` (default 0) and, with ``end``, ``t_end_s`` (null: to the end; after the start)."""
    ts = o.number("t_start_s", 0.0, ge=0.0, le=MAX_TIME_S)
    te = o.number("t_end_s", None, gt=FieldBound(ts), le=MAX_TIME_S) if end else None
    return ts, te


def message(ctx: Ctx, o: Obj, codec: Any) -> str:
    """``message``: a DBC message name, or ``*`` (every frame; the default)."""
    msg = o.string("message", "*", nonempty=True)
    if msg == "*":
        return msg
    if msg not in codec.messages:
        ctx.fail(o.at("message"), f"unknown message {msg!r}; the DBC has {', '.join(codec.messages)} (or '*')")
    return msg


def check_sender(ctx: Ctx, o: Obj, codec: Any, node: str, msg: str) -> None:
    """``node`` must send ``msg`` (the DBC's senders): a fault on its send path would never see it."""
    if msg == "*":
        return
    senders = codec.spec(msg).senders
    if NODE_DBC[node] not in senders:
        ctx.fail(o.at("node"), f"{msg} is sent by {', '.join(senders) or 'no node'}, not by {NODE_DBC[node]}: "
                               f"a fault on the {node}'s send path never sees it")


def selector(ctx: Ctx, o: Obj) -> tuple[int, Optional[float], int]:
    """``(every_n, probability, seed)``: which matching frames a frame fault takes (not both)."""
    seed = o.integer("seed", 0, ge=0, le=MAX_SEED)
    prob = o.number("probability", None, ge=0.0, le=1.0)
    if prob is not None and "every_n" in o.data and o.data["every_n"] is not None:
        ctx.fail(o.at("every_n"), "give either every_n or probability, not both")
    every_n = o.integer("every_n", 1, ge=1, le=2**31)
    return every_n, prob, seed
