"""The metrics of :func:`bench.report.metrics.compute_metrics`, from a run's series in chunks.

:class:`MetricsAccumulator` takes the chunks of :func:`bench.report.series.iter_series` one at a time
and holds O(1) state in the run's length: sums, counts and maxima that merge across chunks; the step
metrics as "the samples since the last one outside the 2 % band" (the steady state, whose length
only the end of the run fixes); the 95th percentile of |error| from the largest 5 % of the samples
(bounded by the profile's tick count); the set of setpoints received as one byte per setpoint of the
profile. Only a chirp keeps its sweep's samples (24 B a sample from ``t0_s`` to ``t1_s``: the
frequency response needs the whole sweep's spectra), so a chirp's memory is bounded by its sweep.

The values equal ``compute_metrics`` on the joined series to rounding (sums are summed per chunk);
tests/test_judge_chunked.py compares the two on recordings of every shipped profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.report.metrics import _tau_d_frame_nm, chirp_metrics
from bench.report.series import RunSeries

#: the share of |error| samples above the 95th percentile, and two more for the interpolation
_TOP_SHARE = 0.05


@dataclass
class SeriesTotals:
    """What the judge needs of a whole series besides its metrics (the last chunk's counters)."""

    n_samples: int = 0
    tick0: int = 0
    order_misses: int = 0
    bad_frames: int = 0
    rejected_by_node: dict[int, int] | None = None


@dataclass
class _ErrStats:
    """rms, max, and (``top`` set) the 95th percentile and share below 0.1 N m of |error|."""

    n: int = 0
    sum_sq: float = 0.0
    max: float = -math.inf
    below: int = 0
    top: np.ndarray | None = None
    top_cap: int = 0
    dropped: bool = False  # values left out of ``top``

    def add(self, err: np.ndarray) -> None:
        e = np.abs(err[np.isfinite(err)])
        if not e.size:
            return
        self.n += int(e.size)
        self.sum_sq += float(np.sum(e**2))
        self.max = max(self.max, float(np.max(e)))
        self.below += int(np.sum(e < 0.1))
        if self.top is not None:
            self._keep_top(e)

    def _keep_top(self, e: np.ndarray) -> None:
        # the largest values seen: the percentile's two neighbours are among them while the run
        # has at most top_cap / _TOP_SHARE samples (the profile's ticks, see MetricsAccumulator)
        both = np.concatenate([self.top, e])
        if both.size <= self.top_cap:
            self.top = both
        else:
            self.top = np.partition(both, both.size - self.top_cap)[-self.top_cap:]
            self.dropped = True

    def result(self, prefix: str) -> dict[str, float]:
        if self.n == 0:
            return {f"rms_{prefix}error_nm": math.nan, f"max_{prefix}error_nm": math.nan}
        out = {f"rms_{prefix}error_nm": math.sqrt(self.sum_sq / self.n), f"max_{prefix}error_nm": self.max}
        if self.top is not None:
            out["p95_error_nm"] = _percentile_of_top(np.sort(self.top), self.n, 95.0, self.dropped)
            out["fraction_below_0p1_nm"] = self.below / self.n
        return out


def _percentile_of_top(top: np.ndarray, n: int, q: float, dropped: bool) -> float:
    """``np.percentile(a, q)`` (linear) of ``n`` samples whose largest ones are ``top`` (sorted; all of
    them unless ``dropped``). NaN when the two samples it interpolates were not all kept (a series with
    more samples than the bound it was sized for: never exact then, so never given)."""
    if not dropped:
        return float(np.percentile(top, q))
    virtual = (q / 100.0) * (n - 1)
    lo = int(math.floor(virtual))
    hi = min(lo + 1, n - 1)
    first = n - top.size  # the rank of top[0] among all samples
    if lo < first:
        return math.nan
    a, b, g = float(top[lo - first]), float(top[hi - first]), virtual - lo
    return b - (b - a) * (1 - g) if g >= 0.5 else a + (b - a) * g


@dataclass
class _Moments:
    """count, mean and sum of squared deviations (merged by Chan's formula), and zeros, of tau_m."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    zeros: int = 0

    def add(self, x: np.ndarray) -> None:
        if x.size:
            mean = float(np.mean(x))
            self.merge(_Moments(int(x.size), mean, float(np.sum((x - mean) ** 2)), int(np.sum(x == 0.0))))

    def merge(self, other: _Moments) -> None:
        if other.n == 0:
            return
        n = self.n + other.n
        d = other.mean - self.mean
        self.mean += d * other.n / n
        self.m2 += other.m2 + d * d * self.n * other.n / n
        self.n = n
        self.zeros += other.zeros


@dataclass
class _Step:
    """Settling, overshoot, zero effort over the transient and chatter in steady state of a step.

    The samples from the step on fall in three parts: up to the latest one outside the 2 % band
    (``transient``), the one after it (``edge``: the settling time is its time, and whether it lies
    before ``t0 + settling`` is decided at the end in floating point, as ``compute_metrics`` does), and
    the rest (``steady``, kept as moments since an outside sample may still come and make them
    transient)."""

    t0: float
    final: float
    amp: float
    seen: bool = False  # any sample from t0 on
    over: float = -math.inf
    any_outside: bool = False
    outside_last: bool = False  # the latest sample was outside the band
    need_edge: bool = False  # an outside sample came and no sample after it yet
    edge: tuple[float, float] | None = None  # (t, tau_m) of the sample after the latest outside one
    transient: _Moments = field(default_factory=_Moments)
    steady: _Moments = field(default_factory=_Moments)

    def add(self, t: np.ndarray, y: np.ndarray, tau_m: np.ndarray) -> None:
        sel = t >= self.t0
        if not np.any(sel):
            return
        self.seen = True
        ts, ys, ms = t[sel], y[sel], tau_m[sel]
        self.over = max(self.over, float(np.max(np.sign(self.amp) * (ys - self.final))))
        outside = np.abs(ys - self.final) > 0.02 * abs(self.amp)
        hits = np.nonzero(outside)[0]
        if hits.size:  # everything up to the latest outside sample is transient
            last = int(hits[-1])
            self.transient.merge(self.steady)
            self._edge_into(self.transient)
            self.transient.add(_finite(ms[:last + 1]))
            self.any_outside, self.need_edge, self.steady = True, True, _Moments()
            ts, ms = ts[last + 1:], ms[last + 1:]
        self.outside_last = bool(outside[-1])
        if ts.size and self.need_edge:
            self.edge, self.need_edge = (float(ts[0]), float(ms[0])), False
            ms = ms[1:]
        self.steady.add(_finite(ms))

    def _edge_into(self, m: _Moments) -> None:
        if self.edge is not None:
            m.add(_finite(np.asarray([self.edge[1]])))
            self.edge = None

    def result(self) -> dict[str, float]:
        nan = math.nan
        if not self.seen or self.amp == 0.0:
            return {"settling_time_s": nan, "overshoot_pct": nan, "zero_effort_transient_fraction": nan,
                    "tau_m_chatter_rms_nm": nan}
        if not self.any_outside:
            settle = 0.0
        elif self.outside_last:
            settle = nan
        else:
            settle = self.edge[0] - self.t0
        out = {"settling_time_s": settle, "overshoot_pct": max(self.over / abs(self.amp) * 100.0, 0.0)}
        if not math.isfinite(settle):
            return {**out, "zero_effort_transient_fraction": nan, "tau_m_chatter_rms_nm": nan}
        tr, ss = _Moments(), _Moments()
        tr.merge(self.transient)
        ss.merge(self.steady)
        if self.edge is not None:  # t < t0 + settling: transient (compute_metrics' own test)
            (tr if self.edge[0] < self.t0 + settle else ss).add(_finite(np.asarray([self.edge[1]])))
        out["zero_effort_transient_fraction"] = tr.zeros / tr.n if tr.n else nan
        out["tau_m_chatter_rms_nm"] = math.sqrt(ss.m2 / ss.n) if ss.n > 1 else nan
        return out


def _finite(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a)]


class MetricsAccumulator:
    """``compute_metrics(series, signal, duration_s=..., setpoint_period_ticks=..., dt_s=...)`` of a
    series given chunk by chunk (:meth:`add`), with :meth:`result` at the end.

    ``n_ticks_bound``: at most this many samples are expected (the profile's ticks: a sample is a
    distinct tick of the profile's duration); it sizes the share of |error| kept for the exact 95th
    percentile, which is NaN if a series had so many more samples that it cannot be exact."""

    def __init__(self, signal: Any, *, duration_s: float | None = None, setpoint_period_ticks: int | None = None,
                 dt_s: float | None = None, n_ticks_bound: int = 0) -> None:
        self.signal = signal
        self.kind = getattr(signal, "type", None)
        self.err = _ErrStats(top=np.zeros(0), top_cap=int(math.ceil(_TOP_SHARE * n_ticks_bound)) + 2)
        self.true_err = _ErrStats()
        self.truth_rows = 0
        self.samples = 0
        self.t_from = float(getattr(signal, "t0_s", 0.0)) if self.kind == "step" else 0.0
        self.step = None
        if self.kind == "step":
            offset = float(getattr(signal, "offset_nm", 0.0))
            self.step = _Step(self.t_from, offset + float(signal.amplitude_nm), float(signal.amplitude_nm))
        self.zero_sel = self.zero_n = 0
        self.sat = self.has_cmd = self.no_cmd = 0
        self.sweep: list[np.ndarray] = []  # chirps: (t, tau_d, tau_s) of the valid samples in the sweep
        self.sp = None
        if setpoint_period_ticks and dt_s and duration_s is not None and signal is not None:
            self.sp = _Setpoints(signal, setpoint_period_ticks, dt_s, int(round(duration_s / dt_s)))
        self.totals = SeriesTotals()

    def add(self, c: RunSeries) -> None:
        """Take the next chunk."""
        valid = np.isfinite(c.tau_d_nm)
        self.samples += int(valid.sum())
        self.err.add(c.tau_s_nm[valid] - c.tau_d_nm[valid])
        if c.truth_t_s.size:
            self.truth_rows += int(c.truth_t_s.size)
            self.true_err.add(c.truth_tau_s_nm - c.truth_tau_d_nm)
        if self.step is not None:
            self.step.add(c.t_s, c.tau_s_nm, c.tau_m_nm)
        has_cmd = np.isfinite(c.tau_m_nm)
        sel = (c.t_s >= self.t_from) & has_cmd
        self.zero_sel += int(sel.sum())
        self.zero_n += int(np.sum(c.tau_m_nm[sel] == 0.0))
        self.has_cmd += int(has_cmd.sum())
        self.sat += int(np.sum(c.saturated[has_cmd]))
        self.no_cmd += int(np.sum(~has_cmd))
        if self.kind == "chirp":
            t0, t1 = float(getattr(self.signal, "t0_s", 0.0)), float(self.signal.t1_s)
            tv = c.t_s[valid]
            sw = (tv >= t0) & (tv <= t1)
            self.sweep.append(np.stack([tv[sw], c.tau_d_nm[valid][sw], c.tau_s_nm[valid][sw]]))
        if self.sp is not None and c.setpoint_index is not None:
            self.sp.add(c.setpoint_index, c.setpoint_tau_d_nm)
        tot = self.totals
        tot.n_samples += int(c.t_s.size)
        tot.order_misses += int(c.order_misses)
        tot.tick0, tot.bad_frames, tot.rejected_by_node = c.tick0, c.bad_frames, c.rejected_by_node

    def result(self) -> dict[str, Any]:
        """The metrics, as ``compute_metrics`` names and orders them."""
        nan = math.nan
        m: dict[str, Any] = {"samples": self.samples}
        m.update(self.err.result(""))
        if self.truth_rows:
            m.update(self.true_err.result("true_"))
        if self.step is not None:
            m.update(self.step.result())
        m["zero_effort_fraction"] = self.zero_n / self.zero_sel if self.zero_sel else nan
        m["saturated_fraction"] = self.sat / self.has_cmd if self.has_cmd else nan
        m["ticks_without_command"] = self.no_cmd
        if self.kind == "chirp":
            sw = np.concatenate(self.sweep, axis=1) if self.sweep else np.zeros((3, 0))
            m.update(chirp_metrics(sw[0], sw[1], sw[2], self.signal))
        if self.sp is not None:
            m.update(self.sp.result())
        return m


class _Setpoints:
    """Fidelity of the received setpoints and those missing (``setpoint_metrics``), one byte of
    memory per setpoint of the profile."""

    def __init__(self, signal: Any, period_ticks: int, dt_s: float, n_ticks: int) -> None:
        self.signal, self.m, self.dt = signal, period_ticks, dt_s
        self.n_sp = (n_ticks + period_ticks - 1) // period_ticks
        self.got = bytearray(self.n_sp)
        self.fidelity = -math.inf

    def add(self, k: np.ndarray, v: np.ndarray) -> None:
        inside = (k >= 0) & (k < self.n_sp)
        if not np.any(inside):
            return
        ks = k[inside]
        limit = _tau_d_frame_nm()
        expected = np.clip(np.asarray(self.signal.evaluate((ks * self.m) * self.dt)[0], dtype=float), -limit, limit)
        self.fidelity = max(self.fidelity, float(np.max(np.abs(v[inside] - expected))))
        for i in ks.tolist():
            self.got[i] = 1

    def result(self) -> dict[str, Any]:
        if self.n_sp == 0:
            return {}
        if self.fidelity == -math.inf:
            return {"setpoint_fidelity_max_nm": math.nan, "setpoints_missing": self.n_sp,
                    "setpoints_missing_fraction": 1.0}
        missing = self.n_sp - sum(self.got)
        return {"setpoint_fidelity_max_nm": self.fidelity, "setpoints_missing": missing,
                "setpoints_missing_fraction": missing / self.n_sp}
