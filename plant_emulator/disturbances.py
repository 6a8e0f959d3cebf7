"""Human disturbance torques at the joint (Fig. 5: a person pushing, wobbling or holding the link).

Each disturbance is an object with ``torque(t, q, q_dot) -> tau_ext`` (N m, positive = increases q).
They are built from plain mappings (the profile's ``disturbances:`` list; dataclasses with the same
fields are accepted too):

* ``{"type": "push", "t_s", "peak_nm", "duration_s", "shape": "half_sine"|"trapezoid", "ramp_s"}``:
  one push starting at ``t_s``. ``half_sine``: ``peak sin(pi (t - t_s)/duration)``; ``trapezoid``:
  linear ramps of ``ramp_s`` (default ``duration/4``, at most ``duration/2``) up to ``peak`` and back.
  ``peak_nm`` carries the direction (sign).
* ``{"type": "random_pushes", "seed", "rate_hz", "peak_nm": [lo, hi], "duration_s": [lo, hi],
  "shape", "t_start_s": 0, "t_end_s": None}``: pushes arriving as a Poisson process of rate
  ``rate_hz`` in ``[t_start_s, t_end_s)`` (``None`` = the run duration), each with a magnitude uniform
  in ``[lo, hi]``, a random sign and a duration uniform in ``[lo, hi]``; trapezoid ramps are a quarter
  of each push. Events are drawn once from ``numpy.random.default_rng(seed)``, per event in the order
  (gap, magnitude, sign, duration), so they depend only on the seed and the window, and the events of a
  shorter window are a prefix of those of a longer one. Overlapping pushes add.
* ``{"type": "wobble", "amplitude_nm", "freq_hz", "t_start_s": 0, "t_end_s": None, "phase_rad": 0}``:
  ``amplitude sin(2 pi f t + phase)`` (absolute time) in ``[t_start_s, t_end_s)``.
* ``{"type": "grab", "t_start_s", "t_end_s", "stiffness_nm_per_rad", "damping_nms",
  "hand_amplitude_rad", "hand_freq_hz", "hand_offset_rad": 0}``: in ``[t_start_s, t_end_s)`` a hand
  holds the link through a spring-damper to the hand angle
  ``q_h(t) = hand_offset_rad + A sin(2 pi f (t - t_start_s))`` (an *absolute* joint angle, 0 = hanging
  down; the hand motion starts at the offset when the grab starts):
  ``tau = K (q_h - q) + D (q_h' - q_dot)``. If the link is away from ``hand_offset_rad`` at the grab
  start the torque steps, like a real grab.

All intervals are half-open ``[start, end)``. Times in s, torques in N m, angles in rad.
Every ``torque`` accepts float ``q, q_dot`` (float out) or arrays of shape ``(n_runs,)`` (array out).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Mapping
from typing import Any, Iterable, Optional, Sequence, Union

import numpy as np

from plant_emulator.errors import ModelError

__all__ = [
    "SHAPES",
    "Push",
    "RandomPushes",
    "Wobble",
    "Grab",
    "DisturbanceSet",
    "disturbance_from_spec",
    "from_specs",
]

SHAPES = ("half_sine", "trapezoid")
_TWO_PI = 2.0 * math.pi
Real = Union[float, np.ndarray]


def _err(where: str, key: str, reason: str) -> ModelError:
    return ModelError(f"{where}.{key}: {reason}" if where else f"{key}: {reason}")


def _num(where: str, key: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise _err(where, key, f"must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise _err(where, key, f"must be finite, got {v!r}")
    if positive and not f > 0.0:
        raise _err(where, key, f"must be > 0, got {v!r}")
    if nonneg and not f >= 0.0:
        raise _err(where, key, f"must be >= 0, got {v!r}")
    return f


def _shape(where: str, v: Any) -> str:
    if v not in SHAPES:
        raise _err(where, "shape", f"must be one of {SHAPES}, got {v!r}")
    return str(v)


def _end(where: str, key: str, v: Any, start: float) -> Optional[float]:
    if v is None:
        return None
    e = _num(where, key, v)
    if not e > start:
        raise _err(where, key, f"must be > the start time {start}, got {v!r}")
    return e


def _like_q(value: float, q: Real) -> Real:
    """Return ``value`` as a float, or broadcast to q's shape when q is an array."""
    if isinstance(q, np.ndarray):
        return np.full(q.shape, value)
    return value


class Push:
    """One push: a half-sine or trapezoid torque pulse (see module doc)."""

    def __init__(self, t_s: float, peak_nm: float, duration_s: float, shape: str = "half_sine",
                 ramp_s: Optional[float] = None, *, where: str = "") -> None:
        self.t_s = _num(where, "t_s", t_s, nonneg=True)
        self.peak_nm = _num(where, "peak_nm", peak_nm)
        self.duration_s = _num(where, "duration_s", duration_s, positive=True)
        self.shape = _shape(where, shape)
        if ramp_s is None:
            ramp = self.duration_s / 4.0
        else:
            if self.shape != "trapezoid":
                raise _err(where, "ramp_s", "only applies to shape 'trapezoid'")
            ramp = _num(where, "ramp_s", ramp_s, positive=True)
            if ramp > self.duration_s / 2.0:
                raise _err(where, "ramp_s", f"must be <= duration_s/2 = {self.duration_s / 2.0}, got {ramp_s!r}")
        self.ramp_s = ramp
        self.t_end_s = self.t_s + self.duration_s

    def value(self, t: float) -> float:
        """Torque (N m) at time ``t``."""
        s = t - self.t_s
        if s < 0.0 or s >= self.duration_s:
            return 0.0
        if self.shape == "half_sine":
            return self.peak_nm * math.sin(math.pi * s / self.duration_s)
        r = self.ramp_s
        rest = self.duration_s - s
        if s < r:
            return self.peak_nm * s / r
        if rest < r:
            return self.peak_nm * rest / r
        return self.peak_nm

    def torque(self, t: float, q: Real, q_dot: Real) -> Real:
        """Torque at ``t`` (independent of the joint state)."""
        return _like_q(self.value(t), q)


class RandomPushes:
    """Seeded Poisson pushes (see module doc). :meth:`events` draws the pushes of a run."""

    def __init__(self, seed: int, rate_hz: float, peak_nm: Sequence[float], duration_s: Sequence[float],
                 shape: str = "half_sine", t_start_s: float = 0.0, t_end_s: Optional[float] = None,
                 *, where: str = "") -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise _err(where, "seed", f"must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self.rate_hz = _num(where, "rate_hz", rate_hz, positive=True)
        self.peak_nm = self._range(where, "peak_nm", peak_nm, positive=False)
        self.duration_s = self._range(where, "duration_s", duration_s, positive=True)
        self.shape = _shape(where, shape)
        self.t_start_s = _num(where, "t_start_s", t_start_s, nonneg=True)
        self.t_end_s = _end(where, "t_end_s", t_end_s, self.t_start_s)
        self._where = where

    @staticmethod
    def _range(where: str, key: str, v: Any, *, positive: bool) -> tuple[float, float]:
        if isinstance(v, (str, bytes)) or not isinstance(v, (Sequence, np.ndarray)) or len(v) != 2:
            raise _err(where, key, f"must be a [lo, hi] pair, got {v!r}")
        lo = _num(where, key, v[0], positive=positive, nonneg=True)
        hi = _num(where, key, v[1], positive=positive, nonneg=True)
        if hi < lo:
            raise _err(where, key, f"needs lo <= hi, got {list(v)!r}")
        return lo, hi

    def events(self, duration_s: float) -> list[Push]:
        """The pushes starting in ``[t_start_s, min(t_end_s, duration_s))``, in time order."""
        duration = _num(self._where, "duration_s (run)", duration_s, nonneg=True)
        end = duration if self.t_end_s is None else min(self.t_end_s, duration)
        rng = np.random.default_rng(self.seed)
        out: list[Push] = []
        t = self.t_start_s
        lo_p, hi_p = self.peak_nm
        lo_d, hi_d = self.duration_s
        while True:
            t += float(rng.exponential(1.0 / self.rate_hz))
            mag = float(rng.uniform(lo_p, hi_p))
            sign = 1.0 if rng.random() < 0.5 else -1.0
            dur = float(rng.uniform(lo_d, hi_d))
            if t >= end:
                return out
            out.append(Push(t, sign * mag, dur, self.shape))


class _PushTrain:
    """Sum of many pushes, found by bisection on their start times."""

    def __init__(self, pushes: Sequence[Push]) -> None:
        self.pushes = sorted(pushes, key=lambda e: e.t_s)
        self._starts = [e.t_s for e in self.pushes]
        self._max_dur = max((e.duration_s for e in self.pushes), default=0.0)

    def value(self, t: float) -> float:
        i = bisect.bisect_right(self._starts, t) - 1
        total = 0.0
        while i >= 0 and self._starts[i] > t - self._max_dur:
            total += self.pushes[i].value(t)
            i -= 1
        # a push whose start equals t - max_dur is already over (half-open interval)
        return total

    def torque(self, t: float, q: Real, q_dot: Real) -> Real:
        return _like_q(self.value(t), q)


class Wobble:
    """Sinusoidal torque ``amplitude sin(2 pi f t + phase)`` in ``[t_start_s, t_end_s)``."""

    def __init__(self, amplitude_nm: float, freq_hz: float, t_start_s: float = 0.0,
                 t_end_s: Optional[float] = None, phase_rad: float = 0.0, *, where: str = "") -> None:
        self.amplitude_nm = _num(where, "amplitude_nm", amplitude_nm)
        self.freq_hz = _num(where, "freq_hz", freq_hz, positive=True)
        self.t_start_s = _num(where, "t_start_s", t_start_s, nonneg=True)
        self.t_end_s = _end(where, "t_end_s", t_end_s, self.t_start_s)
        self.phase_rad = _num(where, "phase_rad", phase_rad)

    def value(self, t: float) -> float:
        if t < self.t_start_s or (self.t_end_s is not None and t >= self.t_end_s):
            return 0.0
        return self.amplitude_nm * math.sin(_TWO_PI * self.freq_hz * t + self.phase_rad)

    def torque(self, t: float, q: Real, q_dot: Real) -> Real:
        return _like_q(self.value(t), q)


class Grab:
    """A hand holding the link by a spring-damper to a moving absolute hand angle (see module doc)."""

    def __init__(self, t_start_s: float, t_end_s: float, stiffness_nm_per_rad: float, damping_nms: float,
                 hand_amplitude_rad: float, hand_freq_hz: float, hand_offset_rad: float = 0.0,
                 *, where: str = "") -> None:
        self.t_start_s = _num(where, "t_start_s", t_start_s, nonneg=True)
        end = _end(where, "t_end_s", t_end_s, self.t_start_s)
        if end is None:
            raise _err(where, "t_end_s", "is required for a grab")
        self.t_end_s = end
        self.stiffness_nm_per_rad = _num(where, "stiffness_nm_per_rad", stiffness_nm_per_rad, nonneg=True)
        self.damping_nms = _num(where, "damping_nms", damping_nms, nonneg=True)
        self.hand_amplitude_rad = _num(where, "hand_amplitude_rad", hand_amplitude_rad)
        self.hand_freq_hz = _num(where, "hand_freq_hz", hand_freq_hz, nonneg=True)
        self.hand_offset_rad = _num(where, "hand_offset_rad", hand_offset_rad)

    def active(self, t: float) -> bool:
        return self.t_start_s <= t < self.t_end_s

    def hand(self, t: float) -> tuple[float, float]:
        """Hand angle and rate ``(q_h, q_h_dot)`` at ``t`` (meaningful while grabbing)."""
        w = _TWO_PI * self.hand_freq_hz
        s = t - self.t_start_s
        return (self.hand_offset_rad + self.hand_amplitude_rad * math.sin(w * s),
                self.hand_amplitude_rad * w * math.cos(w * s))

    def torque(self, t: float, q: Real, q_dot: Real) -> Real:
        if not self.active(t):
            return _like_q(0.0, q)
        q_h, q_h_dot = self.hand(t)
        return self.stiffness_nm_per_rad * (q_h - q) + self.damping_nms * (q_h_dot - q_dot)


_KEYS: dict[str, tuple[frozenset, frozenset]] = {
    # type: (required keys, optional keys)
    "push": (frozenset({"t_s", "peak_nm", "duration_s"}), frozenset({"shape", "ramp_s"})),
    "random_pushes": (frozenset({"seed", "rate_hz", "peak_nm", "duration_s"}),
                      frozenset({"shape", "t_start_s", "t_end_s"})),
    "wobble": (frozenset({"amplitude_nm", "freq_hz"}), frozenset({"t_start_s", "t_end_s", "phase_rad"})),
    "grab": (frozenset({"t_start_s", "t_end_s", "stiffness_nm_per_rad", "damping_nms", "hand_amplitude_rad",
                        "hand_freq_hz"}), frozenset({"hand_offset_rad"})),
}
_CLASSES = {"push": Push, "random_pushes": RandomPushes, "wobble": Wobble, "grab": Grab}

Disturbance = Union[Push, RandomPushes, Wobble, Grab]


def disturbance_from_spec(spec: Any, index: int = 0) -> Disturbance:
    """Build one disturbance from a mapping (or dataclass) with a ``type`` key (see module doc).

    Raises:
        ModelError: ``"disturbances[<index>].<key>: <reason>"`` for a missing, unknown or invalid key.
    """
    where = f"disturbances[{index}]"
    if dataclasses.is_dataclass(spec) and not isinstance(spec, type):
        spec = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
    if not isinstance(spec, Mapping):
        raise ModelError(f"{where}: must be a mapping, got {type(spec).__name__}")
    kind = spec.get("type")
    if kind not in _KEYS:
        raise _err(where, "type", f"must be one of {sorted(_KEYS)}, got {kind!r}")
    required, optional = _KEYS[kind]
    keys = set(spec) - {"type"}
    for key in sorted(required - keys):
        raise _err(where, key, f"is required for type {kind!r}")
    for key in sorted(keys - required - optional):
        raise _err(where, key, f"is not a field of type {kind!r} (allowed: {sorted(required | optional)})")
    kwargs = {k: v for k, v in spec.items() if k != "type"}
    if kind == "push" and kwargs.get("ramp_s") is None:
        kwargs.pop("ramp_s", None)
    return _CLASSES[kind](**kwargs, where=where)


class DisturbanceSet:
    """The sum of a run's disturbances; ``torque(t, q, q_dot)`` is the external joint torque.

    Args:
        items: disturbance objects (:class:`Push`, :class:`RandomPushes`, :class:`Wobble`,
            :class:`Grab`, or anything with ``torque(t, q, q_dot)``). :class:`RandomPushes` are expanded
            into their events for ``duration_s`` once, here.
        duration_s: run duration (s), >= 0.
    """

    def __init__(self, items: Iterable[Any] = (), duration_s: float = 0.0) -> None:
        self.duration_s = _num("", "duration_s", duration_s, nonneg=True)
        pushes: list[Push] = []
        others: list[Any] = []
        for item in items:
            if isinstance(item, RandomPushes):
                pushes.extend(item.events(self.duration_s))
            elif isinstance(item, Push):
                pushes.append(item)
            elif hasattr(item, "torque"):
                others.append(item)
            else:
                raise ModelError(f"items: {type(item).__name__} has no torque(t, q, q_dot)")
        self.pushes: list[Push] = sorted(pushes, key=lambda e: e.t_s)
        self._train = _PushTrain(self.pushes) if self.pushes else None
        self._others = others

    @classmethod
    def from_specs(cls, specs: Iterable[Any], duration_s: float) -> "DisturbanceSet":
        """Build from the profile's list of mappings (errors name ``disturbances[i].key``)."""
        return cls([disturbance_from_spec(s, i) for i, s in enumerate(specs)], duration_s)

    @property
    def is_empty(self) -> bool:
        """True when there is nothing to apply (the integrator can pass ``disturbance=None``)."""
        return self._train is None and not self._others

    def torque(self, t: float, q: Real = 0.0, q_dot: Real = 0.0) -> Real:
        """Total external joint torque (N m); float for float q, array of q's shape for array q."""
        total: Any = self._train.value(t) if self._train is not None else 0.0
        for item in self._others:
            total = total + item.torque(t, q, q_dot)
        if isinstance(q, np.ndarray) and not isinstance(total, np.ndarray):
            return np.full(q.shape, float(total))
        return total

    __call__ = torque


def from_specs(specs: Iterable[Any], duration_s: float) -> DisturbanceSet:
    """Module-level alias of :meth:`DisturbanceSet.from_specs`."""
    return DisturbanceSet.from_specs(specs, duration_s)
