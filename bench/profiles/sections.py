"""Validators of a profile's list-like sections: disturbances, limits, the realtime budget, faults and
mutant exemptions (the scalar sections are in :mod:`bench.profiles.schema`)."""

from __future__ import annotations

import math
import re
from typing import Any, Optional

from bench.faults.parse import parse_faults as parse_fault_list
from bench.mutants.catalog import MUTANT_NAMES
from bench.profiles.model import (
    BIG,
    BUDGET_METRICS,
    DEFAULT_REALTIME_BUDGET,
    LIMIT_OPS,
    METRICS,
    PUSH_SHAPES,
    Disturbance,
    Grab,
    Limit,
    MutantExemption,
    Push,
    RandomPushes,
    Wobble,
)
from bench.validation import Ctx, FieldBound, Obj, join, type_name

__all__ = ["DISTURBANCE_TYPES", "parse_budget", "parse_disturbance", "parse_exemptions", "parse_faults",
           "parse_limits"]


def _t_end(ctx: Ctx, o: Obj, t_start: float) -> Optional[float]:
    return o.number("t_end_s", None, gt=FieldBound(t_start), le=BIG)


def _interval(ctx: Ctx, path: str, v: Any, *, gt: float | None = None, lo_bound: float = -BIG) -> tuple[float, float]:
    items = ctx.sequence(path, v, min_len=2, max_len=2)
    lo = ctx.number(join(path, 0), items[0], gt=gt, ge=None if gt is not None else lo_bound, le=BIG)
    hi = ctx.number(join(path, 1), items[1], gt=gt, ge=None if gt is not None else lo_bound, le=BIG)
    if hi < lo:
        ctx.fail(path, f"must be [lo, hi] with lo <= hi, got [{lo:g}, {hi:g}]")
    return (lo, hi)


DISTURBANCE_TYPES = ("push", "random_pushes", "wobble", "grab")
_PEAK = 100.0  # |disturbance torque| bound [N m]


def parse_disturbance(ctx: Ctx, path: str, data: Any) -> Disturbance:
    """One ``disturbances[i]`` item, by its ``type``."""
    if not isinstance(data, dict):
        ctx.fail(path, "expected a disturbance mapping with a 'type' key")
    if "type" not in data:
        ctx.fail(join(path, "type"), f"missing required field; one of {', '.join(DISTURBANCE_TYPES)}")
    kind = ctx.choice(join(path, "type"), data["type"], DISTURBANCE_TYPES)
    if kind == "push":
        o = ctx.obj(path, data, ("type", "t_s", "peak_nm", "duration_s", "shape", "ramp_s"))
        t = o.number("t_s", ge=0.0, le=BIG)
        peak = o.number("peak_nm", ge=-_PEAK, le=_PEAK)
        dur = o.number("duration_s", gt=0.0, le=BIG)
        shape = o.choice("shape", PUSH_SHAPES, "half_sine")
        ramp = None
        if shape == "trapezoid":
            ramp = o.number("ramp_s", dur / 4.0, gt=0.0, le=FieldBound(dur / 2.0))
        elif "ramp_s" in o.data:
            ctx.fail(o.at("ramp_s"), "only allowed with shape: trapezoid")
        return Push(t, peak, dur, shape, ramp)
    if kind == "random_pushes":
        o = ctx.obj(
            path, data, ("type", "seed", "rate_hz", "peak_nm", "duration_s", "shape", "t_start_s", "t_end_s")
        )
        seed = o.integer("seed", ge=0, le=2**63 - 1)
        rate = o.number("rate_hz", gt=0.0, le=1000.0)
        peak = _interval(ctx, o.at("peak_nm"), o.raw("peak_nm"), lo_bound=-_PEAK)
        if abs(peak[1]) > _PEAK:
            ctx.fail(o.at("peak_nm"), f"|peak| must be <= {_PEAK:g} N m")
        dur = _interval(ctx, o.at("duration_s"), o.raw("duration_s"), gt=0.0)
        shape = o.choice("shape", PUSH_SHAPES, "half_sine")
        ts = o.number("t_start_s", 0.0, ge=0.0, le=BIG)
        return RandomPushes(seed, rate, peak, dur, shape, ts, _t_end(ctx, o, ts))
    if kind == "wobble":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "freq_hz", "t_start_s", "t_end_s", "phase_rad"))
        amp = o.number("amplitude_nm", ge=-_PEAK, le=_PEAK)
        f = o.number("freq_hz", gt=0.0, le=1.0e4)
        ts = o.number("t_start_s", 0.0, ge=0.0, le=BIG)
        te = _t_end(ctx, o, ts)
        return Wobble(amp, f, ts, te, o.number("phase_rad", 0.0, ge=-1.0e3, le=1.0e3))
    o = ctx.obj(
        path,
        data,
        (
            "type",
            "t_start_s",
            "t_end_s",
            "stiffness_nm_per_rad",
            "damping_nms",
            "hand_amplitude_rad",
            "hand_freq_hz",
            "hand_offset_rad",
        ),
    )
    ts = o.number("t_start_s", ge=0.0, le=BIG)
    te = o.number("t_end_s", gt=FieldBound(ts), le=BIG)
    return Grab(
        ts,
        te,
        o.number("stiffness_nm_per_rad", ge=0.0, le=BIG),
        o.number("damping_nms", ge=0.0, le=BIG),
        o.number("hand_amplitude_rad", ge=-10.0, le=10.0),
        o.number("hand_freq_hz", ge=0.0, le=1.0e3),
        o.number("hand_offset_rad", 0.0, ge=-10.0, le=10.0),
    )


_LIMIT_RE = re.compile(r"^\s*(<=|>=|==|<|>)\s*(\S+)\s*$")


def _parse_limit_text(ctx: Ctx, path: str, metric: str, v: Any) -> Limit:
    ctx.shape(path, {"type": "string", "pattern": _LIMIT_RE.pattern})
    if not isinstance(v, str):
        ctx.fail(path, f"expected a string like '<= 0.2' or a mapping {{min: x, max: y}}, got {type_name(v)}")
    m = _LIMIT_RE.match(v)
    if not m:
        ctx.fail(path, f"expected '<op> <number>' with op in {', '.join(LIMIT_OPS)}; got {v!r}")
    try:
        x = float(m.group(2))
    except ValueError:
        ctx.fail(path, f"not a number: {m.group(2)!r}")
    if not math.isfinite(x):
        ctx.fail(path, f"limit value must be finite, got {m.group(2)!r}")
    return Limit(metric, m.group(1), x)


def parse_limits(ctx: Ctx, data: Any, key: str = "limits",
                 metrics: tuple[str, ...] = METRICS) -> tuple[Limit, ...]:
    """The ``limits:`` section (or ``key``): per metric ``'<op> x'``, a list of those, or ``{min, max}``."""
    if data is None:
        return ()
    o = ctx.obj(key, data, metrics)
    out: list[Limit] = []
    for metric in metrics:
        if metric not in o.data:
            continue
        p, v = o.at(metric), o.data[metric]
        if isinstance(v, dict):
            mo = ctx.obj(p, v, ("min", "max"))
            lo = mo.number("min", None, ge=-BIG * 1e6, le=BIG * 1e6)
            hi = mo.number("max", None, ge=-BIG * 1e6, le=BIG * 1e6)
            if lo is None and hi is None:
                ctx.fail(p, "needs min and/or max")
            if lo is not None and hi is not None and hi < lo:
                ctx.fail(p, f"min {lo:g} > max {hi:g}")
            if lo is not None:
                out.append(Limit(metric, ">=", lo))
            if hi is not None:
                out.append(Limit(metric, "<=", hi))
        elif isinstance(v, list):
            items = ctx.sequence(p, v, min_len=1, max_len=8)
            out.extend(_parse_limit_text(ctx, join(p, i), metric, s) for i, s in enumerate(items))
        else:
            out.append(_parse_limit_text(ctx, p, metric, v))
    return tuple(out)


def parse_exemptions(ctx: Ctx, data: Any) -> tuple[MutantExemption, ...]:
    """The ``mutant_exemptions:`` list: a known mutant (once) and a non-empty reason each."""
    if data is None:
        return ()
    items = ctx.sequence("mutant_exemptions", data, max_len=64)
    out: list[MutantExemption] = []
    for i, item in enumerate(items):
        o = ctx.obj(join("mutant_exemptions", i), item, ("mutant", "reason"))
        name = o.choice("mutant", MUTANT_NAMES)
        reason = o.string("reason", nonempty=True)
        if any(e.mutant == name for e in out):
            ctx.fail(o.at("mutant"), f"{name!r} is exempted twice")
        out.append(MutantExemption(name, reason.strip()))
    return tuple(out)
def parse_budget(ctx: Ctx, data: Any) -> tuple[Limit, ...]:
    """The ``realtime:`` section: bounds on the run's real-time figures, each replacing the default
    bound on the same metric (the defaults on the other metrics stay)."""
    given = parse_limits(ctx, data, "realtime", BUDGET_METRICS)
    named = {lim.metric for lim in given}
    return tuple(lim for lim in DEFAULT_REALTIME_BUDGET if lim.metric not in named) + given


def parse_faults(ctx: Ctx, data: Any) -> tuple[Any, ...]:
    """The ``faults:`` list (:mod:`bench.faults` specs, validated against the DBC)."""
    if data is None:
        return ()
    return parse_fault_list(ctx, "faults", data)
