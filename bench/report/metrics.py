"""Run metrics, computed from a :class:`RunSeries` (and so from the recording alone).

Definitions (error = measured spring torque - tau_d, N m; samples are control ticks that have a
setpoint in effect):

- ``rms_error_nm``, ``max_error_nm``, ``p95_error_nm``: of |error|; for step signals they are taken over
  the whole run, transient included, so judge steps by ``settling_time_s`` and ``overshoot_pct``.
- ``fraction_below_0p1_nm``: share of samples with |error| < 0.1 N m (the paper's Fig. 5 figure).
- ``rms_true_error_nm``, ``max_true_error_nm``: the same for the emulator's true spring torque.
- ``settling_time_s`` (steps): time from the step until the measured torque last leaves the 2 % band
  around the final value; ``overshoot_pct``: peak excursion beyond the final value, % of the step.
- ``zero_effort_fraction``: share of commanded ticks whose tau_m is exactly 0 (the QP's passive
  intervals, Fig. 2), counted from the step (or the start) on; ``saturated_fraction``: share of ticks
  whose command says saturated.
- ``bandwidth_hz`` (chirps): lowest frequency in [f0, f1] where the measured torque-tracking gain
  |T(f)| = |S_ys / S_yy| drops below -3 dB, from the run's spectra averaged over log-spaced bands;
  ``f1`` when it never drops (a lower bound: ``bandwidth_lower_bound`` is then true).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.report.series import RunSeries

_DB3 = 10 ** (-3 / 20)


def _finite(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a)]


def _err_stats(err: np.ndarray, prefix: str) -> dict[str, float]:
    e = np.abs(_finite(err))
    if e.size == 0:
        return {f"rms_{prefix}error_nm": math.nan, f"max_{prefix}error_nm": math.nan}
    out = {
        f"rms_{prefix}error_nm": float(np.sqrt(np.mean(e**2))),
        f"max_{prefix}error_nm": float(np.max(e)),
    }
    if not prefix:
        out["p95_error_nm"] = float(np.percentile(e, 95))
        out["fraction_below_0p1_nm"] = float(np.mean(e < 0.1))
    return out


def step_metrics(t: np.ndarray, y: np.ndarray, t0_s: float, start_nm: float, final_nm: float) -> dict[str, float]:
    """Settling time (2 % band) and overshoot of a step from ``start_nm`` to ``final_nm`` at ``t0_s``."""
    amp = final_nm - start_nm
    sel = t >= t0_s
    if not np.any(sel) or amp == 0.0:
        return {"settling_time_s": math.nan, "overshoot_pct": math.nan}
    ts, ys = t[sel], y[sel]
    outside = np.abs(ys - final_nm) > 0.02 * abs(amp)
    if not np.any(outside):
        settle = 0.0
    else:
        last = int(np.nonzero(outside)[0][-1])
        settle = math.nan if last == len(ys) - 1 else float(ts[last + 1] - t0_s)
    over = float(np.max(np.sign(amp) * (ys - final_nm)) / abs(amp) * 100.0)
    return {"settling_time_s": settle, "overshoot_pct": max(over, 0.0)}


def tracking_gain(t: np.ndarray, u: np.ndarray, y: np.ndarray, f_lo: float, f_hi: float, n_bands: int = 24):
    """Frequency response |Y/U| of a chirp run, averaged over log-spaced bands in [f_lo, f_hi].

    Returns (band centre frequencies in Hz, gains). Uses the whole-record spectra with the input's
    energy as weight in each band: H_band = sum(Y U*) / sum(|U|^2).
    """
    dt = float(np.median(np.diff(t)))
    u = u - np.mean(u)
    y = y - np.mean(y)
    win = np.hanning(len(u))
    U = np.fft.rfft(u * win)
    Y = np.fft.rfft(y * win)
    f = np.fft.rfftfreq(len(u), dt)
    edges = np.geomspace(f_lo, f_hi, n_bands + 1)
    fc, g = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi)
        pu = np.sum(np.abs(U[m]) ** 2)
        if not np.any(m) or pu == 0.0:
            continue
        fc.append(math.sqrt(lo * hi))
        g.append(float(np.abs(np.sum(Y[m] * np.conj(U[m]))) / pu))
    return np.asarray(fc), np.asarray(g)


def compute_metrics(series: RunSeries, signal: Any, *, duration_s: float | None = None) -> dict[str, Any]:
    """All metrics of one run. ``signal`` is the profile's tau_d signal (its ``type`` selects extras)."""
    valid = np.isfinite(series.tau_d_nm)
    err = series.tau_s_nm[valid] - series.tau_d_nm[valid]
    m: dict[str, Any] = {"samples": int(valid.sum())}
    m.update(_err_stats(err, ""))
    if series.truth_t_s.size:
        m.update(_err_stats(series.truth_tau_s_nm - series.truth_tau_d_nm, "true_"))
    kind = getattr(signal, "type", None)
    t_from = float(getattr(signal, "t0_s", 0.0)) if kind == "step" else 0.0
    if kind == "step":
        offset = float(getattr(signal, "offset_nm", 0.0))
        m.update(step_metrics(series.t_s, series.tau_s_nm, t_from, offset, offset + float(signal.amplitude_nm)))
    tau_m = series.tau_m_nm
    sel = (series.t_s >= t_from) & np.isfinite(tau_m)
    m["zero_effort_fraction"] = float(np.mean(tau_m[sel] == 0.0)) if np.any(sel) else math.nan
    has_cmd = np.isfinite(tau_m)
    m["saturated_fraction"] = float(np.mean(series.saturated[has_cmd])) if np.any(has_cmd) else math.nan
    m["ticks_without_command"] = int(np.sum(~has_cmd))
    if kind == "chirp" and np.sum(valid) > 16:
        f_lo, f_hi = float(signal.f0_hz), float(signal.f1_hz)
        tv = series.t_s[valid]
        sweep = (tv >= float(getattr(signal, "t0_s", 0.0))) & (tv <= float(signal.t1_s))
        fc, g = tracking_gain(tv[sweep], series.tau_d_nm[valid][sweep], series.tau_s_nm[valid][sweep], f_lo, f_hi)
        below = np.nonzero(g < _DB3)[0]
        m["bandwidth_hz"] = float(fc[below[0]]) if below.size else f_hi
        m["bandwidth_lower_bound"] = not below.size
        m["gain_min_db"] = float(20 * np.log10(np.min(g))) if g.size else math.nan
    return m
