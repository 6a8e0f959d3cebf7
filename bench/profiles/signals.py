"""Desired-torque (tau_d) signal generators.

Every signal is a frozen dataclass with ``evaluate(t) -> (tau, tau_dot, tau_ddot)`` [N m, N m/s, N m/s^2]:

- ``t`` a Python/NumPy scalar: pure ``math`` path, returns three floats;
- ``t`` an array: vectorised NumPy path, returns three arrays of ``t``'s shape.

Derivatives are analytic (one-sided at the discontinuities of step/square/ramp/sequence, where the
piece that owns the instant ``t`` is used). ``peak_abs()`` is an analytic upper bound on ``|tau|``
used to check the TorqueSetpoint frame range (:data:`TAU_D_FRAME_LIMIT_NM`).

Conventions
-----------
- ``step``: ``offset`` for ``t < t0``, ``offset + amplitude`` for ``t >= t0``.
- ``sine``: ``offset + A sin(2 pi f (t - t0) + phase)`` for ``t >= t0``; before ``t0`` it holds its
  ``t0`` value (``offset + A sin(phase)``) with zero derivatives.
- ``chirp``: ``offset + A sin(phi(t))`` with ``phi(t0) = 0`` and instantaneous frequency
  ``phi'/(2 pi)`` going from ``f0`` at ``t0`` to ``f1`` at ``t1`` (``linear``: f linear in time;
  ``logarithmic``: f geometric in time). Before ``t0``: ``offset``, zero derivatives. After ``t1`` the
  chirp HOLDS ``f1`` (continues as a sine at ``f1`` with continuous phase).
- ``square``: ``offset + A`` for the first ``duty`` fraction of each period from ``t0``, ``offset - A``
  for the rest; ``offset`` before ``t0``; derivatives 0.
- ``ramp``: ``start`` before ``t0``, linear to ``end`` at ``t1``, ``end`` after.
- ``constant``: ``value``.
- ``sum``: the sum of its terms.
- ``sequence``: piecewise in time; segment i owns ``[start_i, start_i + duration_i)`` and evaluates
  its signal in local time ``t - start_i``. The first segment also owns ``t < 0`` and the last one
  continues past its end (evaluated in its own local time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Union

import numpy as np

from bench.validation import Ctx, FieldBound, join

#: |tau_d| range of the TorqueSetpoint frame [N m].
TAU_D_FRAME_LIMIT_NM = 32.7
#: Maximum nesting depth of composite signals (guards recursive YAML aliases too).
MAX_SIGNAL_DEPTH = 8

_TWO_PI = 2.0 * math.pi
_T_MAX = 1.0e6  # any time field must be below this [s]

Triple = tuple[Any, Any, Any]


def _is_scalar(t: Any) -> bool:
    return np.ndim(t) == 0


def _zeros_like(t: np.ndarray) -> np.ndarray:
    return np.zeros(t.shape, dtype=float)


@dataclass(frozen=True, slots=True)
class Step:
    amplitude_nm: float
    t0_s: float = 0.0
    offset_nm: float = 0.0
    type: ClassVar[str] = "step"

    def evaluate(self, t: Any) -> Triple:
        if _is_scalar(t):
            return (self.offset_nm + self.amplitude_nm if float(t) >= self.t0_s else self.offset_nm), 0.0, 0.0
        t = np.asarray(t, dtype=float)
        tau = np.where(t >= self.t0_s, self.offset_nm + self.amplitude_nm, self.offset_nm)
        return tau, _zeros_like(t), _zeros_like(t)

    def peak_abs(self) -> float:
        return max(abs(self.offset_nm), abs(self.offset_nm + self.amplitude_nm))


@dataclass(frozen=True, slots=True)
class Sine:
    amplitude_nm: float
    freq_hz: float
    offset_nm: float = 0.0
    phase_rad: float = 0.0
    t0_s: float = 0.0
    type: ClassVar[str] = "sine"

    def evaluate(self, t: Any) -> Triple:
        a, w = self.amplitude_nm, _TWO_PI * self.freq_hz
        if _is_scalar(t):
            t = float(t)
            if t < self.t0_s:
                return self.offset_nm + a * math.sin(self.phase_rad), 0.0, 0.0
            x = w * (t - self.t0_s) + self.phase_rad
            s, c = math.sin(x), math.cos(x)
            return self.offset_nm + a * s, a * w * c, -a * w * w * s
        t = np.asarray(t, dtype=float)
        on = t >= self.t0_s
        x = w * np.where(on, t - self.t0_s, 0.0) + self.phase_rad
        s, c = np.sin(x), np.cos(x)
        return self.offset_nm + a * s, np.where(on, a * w * c, 0.0), np.where(on, -a * w * w * s, 0.0)

    def peak_abs(self) -> float:
        return abs(self.offset_nm) + abs(self.amplitude_nm)


@dataclass(frozen=True, slots=True)
class Chirp:
    amplitude_nm: float
    f0_hz: float
    f1_hz: float
    t1_s: float
    t0_s: float = 0.0
    method: str = "linear"
    offset_nm: float = 0.0
    type: ClassVar[str] = "chirp"

    # phase phi(tau), phi'(tau), phi''(tau) for local time tau >= 0 -------------------------------
    def _phase_scalar(self, tau: float) -> tuple[float, float, float]:
        T, f0, f1 = self.t1_s - self.t0_s, self.f0_hz, self.f1_hz
        if tau > T:
            p_end = self._phase_scalar(T)[0]
            return p_end + _TWO_PI * f1 * (tau - T), _TWO_PI * f1, 0.0
        if self.method == "logarithmic" and f0 != f1:
            L = math.log(f1 / f0)
            e = math.exp(L * tau / T)
            return _TWO_PI * f0 * T / L * (e - 1.0), _TWO_PI * f0 * e, _TWO_PI * f0 * e * L / T
        k = (f1 - f0) / T
        return _TWO_PI * (f0 * tau + 0.5 * k * tau * tau), _TWO_PI * (f0 + k * tau), _TWO_PI * k

    def _phase_array(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T, f0, f1 = self.t1_s - self.t0_s, self.f0_hz, self.f1_hz
        tc = np.minimum(tau, T)
        if self.method == "logarithmic" and f0 != f1:
            L = math.log(f1 / f0)
            e = np.exp(L * tc / T)
            p, p1, p2 = _TWO_PI * f0 * T / L * (e - 1.0), _TWO_PI * f0 * e, _TWO_PI * f0 * e * L / T
        else:
            k = (f1 - f0) / T
            p, p1 = _TWO_PI * (f0 * tc + 0.5 * k * tc * tc), _TWO_PI * (f0 + k * tc)
            p2 = np.full(tc.shape, _TWO_PI * k)
        after = tau > T
        if np.any(after):
            p_end = self._phase_scalar(T)[0]
            p = np.where(after, p_end + _TWO_PI * f1 * (tau - T), p)
            p1 = np.where(after, _TWO_PI * f1, p1)
            p2 = np.where(after, 0.0, p2)
        return p, p1, p2

    def evaluate(self, t: Any) -> Triple:
        a = self.amplitude_nm
        if _is_scalar(t):
            t = float(t)
            if t < self.t0_s:
                return self.offset_nm, 0.0, 0.0
            p, p1, p2 = self._phase_scalar(t - self.t0_s)
            s, c = math.sin(p), math.cos(p)
            return self.offset_nm + a * s, a * c * p1, a * (c * p2 - s * p1 * p1)
        t = np.asarray(t, dtype=float)
        on = t >= self.t0_s
        p, p1, p2 = self._phase_array(np.where(on, t - self.t0_s, 0.0))
        s, c = np.sin(p), np.cos(p)
        tau = np.where(on, self.offset_nm + a * s, self.offset_nm)
        return tau, np.where(on, a * c * p1, 0.0), np.where(on, a * (c * p2 - s * p1 * p1), 0.0)

    def instantaneous_freq_hz(self, t: Any) -> Any:
        """phi'(t)/(2 pi): f0 before t0, f1 after t1."""
        if _is_scalar(t):
            return self._phase_scalar(max(float(t) - self.t0_s, 0.0))[1] / _TWO_PI
        t = np.asarray(t, dtype=float)
        return self._phase_array(np.maximum(t - self.t0_s, 0.0))[1] / _TWO_PI

    def peak_abs(self) -> float:
        return abs(self.offset_nm) + abs(self.amplitude_nm)


@dataclass(frozen=True, slots=True)
class Square:
    amplitude_nm: float
    freq_hz: float
    offset_nm: float = 0.0
    duty: float = 0.5
    t0_s: float = 0.0
    type: ClassVar[str] = "square"

    def evaluate(self, t: Any) -> Triple:
        hi, lo = self.offset_nm + self.amplitude_nm, self.offset_nm - self.amplitude_nm
        if _is_scalar(t):
            t = float(t)
            if t < self.t0_s:
                return self.offset_nm, 0.0, 0.0
            frac = ((t - self.t0_s) * self.freq_hz) % 1.0
            return (hi if frac < self.duty else lo), 0.0, 0.0
        t = np.asarray(t, dtype=float)
        frac = np.mod((t - self.t0_s) * self.freq_hz, 1.0)
        tau = np.where(t < self.t0_s, self.offset_nm, np.where(frac < self.duty, hi, lo))
        return tau, _zeros_like(t), _zeros_like(t)

    def peak_abs(self) -> float:
        return max(abs(self.offset_nm + self.amplitude_nm), abs(self.offset_nm - self.amplitude_nm))


@dataclass(frozen=True, slots=True)
class Ramp:
    end_nm: float
    t1_s: float
    start_nm: float = 0.0
    t0_s: float = 0.0
    type: ClassVar[str] = "ramp"

    @property
    def slope_nm_per_s(self) -> float:
        return (self.end_nm - self.start_nm) / (self.t1_s - self.t0_s)

    def evaluate(self, t: Any) -> Triple:
        k = self.slope_nm_per_s
        if _is_scalar(t):
            t = float(t)
            if t < self.t0_s:
                return self.start_nm, 0.0, 0.0
            if t >= self.t1_s:
                return self.end_nm, 0.0, 0.0
            return self.start_nm + k * (t - self.t0_s), k, 0.0
        t = np.asarray(t, dtype=float)
        inside = (t >= self.t0_s) & (t < self.t1_s)
        tau = np.where(
            t < self.t0_s, self.start_nm, np.where(t >= self.t1_s, self.end_nm, self.start_nm + k * (t - self.t0_s))
        )
        return tau, np.where(inside, k, 0.0), _zeros_like(t)

    def peak_abs(self) -> float:
        return max(abs(self.start_nm), abs(self.end_nm))


@dataclass(frozen=True, slots=True)
class Constant:
    value_nm: float
    type: ClassVar[str] = "constant"

    def evaluate(self, t: Any) -> Triple:
        if _is_scalar(t):
            return self.value_nm, 0.0, 0.0
        t = np.asarray(t, dtype=float)
        return np.full(t.shape, self.value_nm), _zeros_like(t), _zeros_like(t)

    def peak_abs(self) -> float:
        return abs(self.value_nm)


@dataclass(frozen=True, slots=True)
class Sum:
    terms: tuple["Signal", ...]
    type: ClassVar[str] = "sum"

    def evaluate(self, t: Any) -> Triple:
        if _is_scalar(t):
            a = b = c = 0.0
            for s in self.terms:
                x, y, z = s.evaluate(t)
                a, b, c = a + x, b + y, c + z
            return a, b, c
        t = np.asarray(t, dtype=float)
        a, b, c = _zeros_like(t), _zeros_like(t), _zeros_like(t)
        for s in self.terms:
            x, y, z = s.evaluate(t)
            a, b, c = a + x, b + y, c + z
        return a, b, c

    def peak_abs(self) -> float:
        return sum(s.peak_abs() for s in self.terms)


@dataclass(frozen=True, slots=True)
class Segment:
    duration_s: float
    signal: "Signal"


@dataclass(frozen=True, slots=True)
class Sequence:
    segments: tuple[Segment, ...]
    type: ClassVar[str] = "sequence"

    @property
    def starts_s(self) -> tuple[float, ...]:
        out, acc = [], 0.0
        for seg in self.segments:
            out.append(acc)
            acc += seg.duration_s
        return tuple(out)

    def evaluate(self, t: Any) -> Triple:
        starts = self.starts_s
        if _is_scalar(t):
            t = float(t)
            i = 0
            while i + 1 < len(starts) and t >= starts[i + 1]:
                i += 1
            return self.segments[i].signal.evaluate(t - starts[i])
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(np.asarray(starts[1:], dtype=float), t, side="right")
        a, b, c = _zeros_like(t), _zeros_like(t), _zeros_like(t)
        for i, seg in enumerate(self.segments):
            m = idx == i
            if np.any(m):
                x, y, z = seg.signal.evaluate(t[m] - starts[i])
                a[m], b[m], c[m] = x, y, z
        return a, b, c

    def peak_abs(self) -> float:
        return max(seg.signal.peak_abs() for seg in self.segments)


Signal = Union[Step, Sine, Chirp, Square, Ramp, Constant, Sum, Sequence]

SIGNAL_TYPES: dict[str, type] = {
    c.type: c for c in (Step, Sine, Chirp, Square, Ramp, Constant, Sum, Sequence)
}


# ------------------------------------------------------------------------------------------------
# parsing and dumping
# ------------------------------------------------------------------------------------------------
def _amp(o: Any, key: str, default: Any = None) -> float:
    kw = {} if default is None else {"default": default}
    return o.number(key, **kw, ge=-TAU_D_FRAME_LIMIT_NM * 4, le=TAU_D_FRAME_LIMIT_NM * 4)


def _time(o: Any, key: str, default: Any = None) -> float:
    kw = {} if default is None else {"default": default}
    return o.number(key, **kw, ge=0.0, le=_T_MAX)


def parse_signal(ctx: Ctx, data: Any, path: str, depth: int = 0) -> Signal:
    """Validate one signal mapping (``{type: ..., ...}``) and build the dataclass."""
    if depth > MAX_SIGNAL_DEPTH:
        ctx.fail(path, f"composite signals nested deeper than {MAX_SIGNAL_DEPTH} levels")
    if not isinstance(data, dict):
        ctx.fail(path, f"expected a signal mapping with a 'type' key, got {type(data).__name__}")
    if "type" not in data:
        ctx.fail(join(path, "type"), f"missing required field; one of {', '.join(SIGNAL_TYPES)}")
    kind = ctx.choice(join(path, "type"), data["type"], SIGNAL_TYPES)
    if kind == "step":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "t0_s", "offset_nm"))
        return Step(_amp(o, "amplitude_nm"), _time(o, "t0_s", 0.0), _amp(o, "offset_nm", 0.0))
    if kind == "sine":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "freq_hz", "offset_nm", "phase_rad", "t0_s"))
        return Sine(
            _amp(o, "amplitude_nm"),
            o.number("freq_hz", gt=0.0, le=1.0e4),
            _amp(o, "offset_nm", 0.0),
            o.number("phase_rad", 0.0, ge=-1.0e3, le=1.0e3),
            _time(o, "t0_s", 0.0),
        )
    if kind == "chirp":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "f0_hz", "f1_hz", "t0_s", "t1_s", "method", "offset_nm"))
        method = o.choice("method", ("linear", "logarithmic"), "linear")
        fmin = 0.0 if method == "linear" else None
        f0 = o.number("f0_hz", ge=fmin, gt=None if method == "linear" else 0.0, le=1.0e4)
        f1 = o.number("f1_hz", gt=0.0, le=1.0e4)
        t0 = _time(o, "t0_s", 0.0)
        t1 = o.number("t1_s", gt=FieldBound(t0), le=_T_MAX)
        return Chirp(_amp(o, "amplitude_nm"), f0, f1, t1, t0, method, _amp(o, "offset_nm", 0.0))
    if kind == "square":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "freq_hz", "offset_nm", "duty", "t0_s"))
        return Square(
            _amp(o, "amplitude_nm"),
            o.number("freq_hz", gt=0.0, le=1.0e4),
            _amp(o, "offset_nm", 0.0),
            o.number("duty", 0.5, gt=0.0, lt=1.0),
            _time(o, "t0_s", 0.0),
        )
    if kind == "ramp":
        o = ctx.obj(path, data, ("type", "start_nm", "end_nm", "t0_s", "t1_s"))
        t0 = _time(o, "t0_s", 0.0)
        return Ramp(_amp(o, "end_nm"), o.number("t1_s", gt=FieldBound(t0), le=_T_MAX), _amp(o, "start_nm", 0.0), t0)
    if kind == "constant":
        o = ctx.obj(path, data, ("type", "value_nm"))
        return Constant(_amp(o, "value_nm"))
    if kind == "sum":
        o = ctx.obj(path, data, ("type", "terms"))
        p = o.at("terms")
        items = ctx.sequence(p, o.raw("terms"), min_len=1, max_len=64)
        return Sum(tuple(parse_signal(ctx, s, join(p, i), depth + 1) for i, s in enumerate(items)))
    # sequence
    o = ctx.obj(path, data, ("type", "segments"))
    p = o.at("segments")
    items = ctx.sequence(p, o.raw("segments"), min_len=1, max_len=256)
    segs = []
    for i, item in enumerate(items):
        so = ctx.obj(join(p, i), item, ("duration_s", "signal"))
        segs.append(
            Segment(
                so.number("duration_s", gt=0.0, le=_T_MAX),
                parse_signal(ctx, so.raw("signal"), so.at("signal"), depth + 1),
            )
        )
    return Sequence(tuple(segs))


def signal_to_dict(sig: Signal) -> dict[str, Any]:
    """Plain mapping (all defaults filled in) that :func:`parse_signal` turns back into ``sig``."""
    if isinstance(sig, Sum):
        return {"type": "sum", "terms": [signal_to_dict(s) for s in sig.terms]}
    if isinstance(sig, Sequence):
        return {
            "type": "sequence",
            "segments": [{"duration_s": s.duration_s, "signal": signal_to_dict(s.signal)} for s in sig.segments],
        }
    out: dict[str, Any] = {"type": sig.type}
    for name in sig.__dataclass_fields__:
        out[name] = getattr(sig, name)
    return out


def check_signal_range(ctx: Ctx, sig: Signal, path: str) -> None:
    """Reject a signal whose analytic peak bound exceeds the TorqueSetpoint frame's |tau_d| range."""
    peak = sig.peak_abs()
    if not peak <= TAU_D_FRAME_LIMIT_NM:
        ctx.fail(
            path,
            f"peak |tau_d| bound {peak:g} N m exceeds the TorqueSetpoint frame range "
            f"+-{TAU_D_FRAME_LIMIT_NM} N m (amplitude + |offset|, summed over terms)",
        )
