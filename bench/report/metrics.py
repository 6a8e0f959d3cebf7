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
- ``zero_effort_transient_fraction`` (steps): the same share over the transient only, from the step
  to the settling time (Fig. 2's claim: the QP exerts no effort while the natural dynamics meet the CLF
  condition); NaN when the run never settles. ``tau_m_chatter_rms_nm`` (steps): rms of tau_m about its
  mean in steady state (from settling to the end), the chatter that encoder quantisation and the rate
  estimate cause while holding a constant torque (constant with exact states).
- ``setpoint_fidelity_max_nm``: max |TauD received - TauD the profile's signal gives| over the valid
  setpoints received (setpoint k regenerated at t = k * m * dt, clipped to the frame range, exactly as
  the bench computes it); a stream that is flat, late, or shifted by a lost frame fails it.
  ``setpoints_missing``: setpoints of the profile (one per setpoint period of the duration) never
  received valid; ``setpoints_missing_fraction`` the same as a share. Both NaN without a setpoint.
- ``bandwidth_hz`` (chirps): lowest frequency in [f0, f1] where the measured torque-tracking gain
  |T(f)| = |S_ys / S_yy| drops below -3 dB, from the run's spectra averaged over log-spaced bands;
  ``f1`` when it never drops (a lower bound: ``bandwidth_lower_bound`` is then true). A band whose
  recorded input has less than 1 % of the energy the profile's chirp puts there (a flat or broken
  setpoint stream, a run cut short) has no gain: ``bandwidth_hz`` is then NaN, which fails its limit.
  ``gain_max_db`` is the peak gain (resonant peaking), ``gain_min_db`` the lowest, and
  ``phase_lag_top_deg`` the phase lag of tau_s behind tau_d while the chirp sweeps the top band
  (a least-squares fit on the chirp's own phase; NaN when unexcited).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from bench.protocol import Codec
from bench.report.series import RunSeries

_DB3 = 10 ** (-3 / 20)
#: a chirp band counts as excited when its input has at least this share of the profile's energy there
_MIN_BAND_ENERGY = 0.01


@functools.lru_cache(maxsize=1)
def _tau_d_frame_nm() -> float:
    """The magnitude the TorqueSetpoint frame's TauD carries (the bench clips setpoints to it), from the DBC."""
    return Codec.load().symmetric_limit("TorqueSetpoint", "TauD")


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


def tracking_gain(t: np.ndarray, u: np.ndarray, y: np.ndarray, f_lo: float, f_hi: float, n_bands: int = 24,
                  u_ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frequency response Y/U of a chirp run, averaged over log-spaced bands in [f_lo, f_hi].

    Returns (band centre frequencies in Hz, complex responses). Uses the whole-record spectra with the
    input's energy as weight in each band: H_band = sum(Y U*) / sum(|U|^2). A band without input energy
    (none at all, or less than 1 % of what ``u_ref``, the profile's own input, has there) is NaN.
    """
    dt = float(np.median(np.diff(t)))
    win = np.hanning(len(u))
    U = np.fft.rfft((u - np.mean(u)) * win)
    Y = np.fft.rfft((y - np.mean(y)) * win)
    R = None if u_ref is None else np.fft.rfft((u_ref - np.mean(u_ref)) * win)
    f = np.fft.rfftfreq(len(u), dt)
    edges = np.geomspace(f_lo, f_hi, n_bands + 1)
    fc, h = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi)
        if not np.any(m):
            continue  # narrower than the record's frequency resolution: no band
        fc.append(math.sqrt(lo * hi))
        pu = float(np.sum(np.abs(U[m]) ** 2))
        p_ref = float(np.sum(np.abs(R[m]) ** 2)) if R is not None else pu
        if not pu > 0.0 or not p_ref > 0.0 or pu < _MIN_BAND_ENERGY * p_ref:
            h.append(complex(math.nan, math.nan))
            continue
        h.append(complex(np.sum(Y[m] * np.conj(U[m])) / pu))
    return np.asarray(fc), np.asarray(h, dtype=complex)


def chirp_metrics(t: np.ndarray, u: np.ndarray, y: np.ndarray, signal: Any) -> dict[str, Any]:
    """Bandwidth, peak and lowest gain, top-band phase lag of a chirp run (u = tau_d, y = tau_s)."""
    f_lo, f_hi = float(signal.f0_hz), float(signal.f1_hz)
    t0, t1 = float(getattr(signal, "t0_s", 0.0)), float(signal.t1_s)
    sweep = (t >= t0) & (t <= t1)
    ts = t[sweep]
    nan = {"bandwidth_hz": math.nan, "bandwidth_lower_bound": False, "gain_min_db": math.nan,
           "gain_max_db": math.nan, "phase_lag_top_deg": math.nan}
    if ts.size < 16:
        return nan
    u_ref = np.asarray(signal.evaluate(ts)[0], dtype=float)
    fc, h = tracking_gain(ts, u[sweep], y[sweep], f_lo, f_hi, u_ref=u_ref)
    if fc.size == 0:
        return nan
    # bands the sweep never reached within the record (cut short, or t1 beyond the run) have no input
    f_reached = float(signal.instantaneous_freq_hz(float(ts[-1])))
    edges_lo = fc / (f_hi / f_lo) ** (0.5 / 24)
    h = np.where(edges_lo * (1 - 1e-9) > max(f_reached, f_lo), complex(math.nan, math.nan), h)
    g = np.abs(h)
    excited = np.isfinite(g)
    out: dict[str, Any] = {}
    if not excited.all():  # no gain where the input had no energy: no bandwidth either
        out["bandwidth_hz"], out["bandwidth_lower_bound"] = math.nan, False
    else:
        below = np.nonzero(g < _DB3)[0]
        out["bandwidth_hz"] = float(fc[below[0]]) if below.size else f_hi
        out["bandwidth_lower_bound"] = not below.size
    out["gain_min_db"] = float(20 * np.log10(np.min(g))) if excited.all() else math.nan
    out["gain_max_db"] = float(20 * np.log10(np.max(g))) if excited.all() else math.nan
    out["phase_lag_top_deg"] = _top_phase_lag_deg(ts, u[sweep], y[sweep], signal) if excited[-1] else math.nan
    return out


def _top_phase_lag_deg(t: np.ndarray, u: np.ndarray, y: np.ndarray, signal: Any, n_bands: int = 24) -> float:
    """Phase lag of y behind u where the chirp sweeps the top band, in degrees (positive: y lags).

    Both are fitted by least squares to ``a sin(phi) + b cos(phi) + c`` with the chirp's own phase
    ``phi(t)`` (from the profile's signal) over the samples whose instantaneous frequency lies in the
    top band; the lag is the difference of the two fitted phases (so the setpoints' own hold cancels).
    """
    f_lo, f_hi = float(signal.f0_hz), float(signal.f1_hz)
    top = np.asarray(signal.instantaneous_freq_hz(t)) >= f_hi / (f_hi / f_lo) ** (1.0 / n_bands)
    if np.sum(top) < 16 or signal.amplitude_nm == 0:
        return math.nan
    tt = t[top]
    tau, tau_dot, _ = signal.evaluate(tt)
    a = float(signal.amplitude_nm)
    sin_phi = (np.asarray(tau) - float(signal.offset_nm)) / a
    cos_phi = np.asarray(tau_dot) / (a * 2.0 * math.pi * np.asarray(signal.instantaneous_freq_hz(tt)))
    basis = np.stack([sin_phi, cos_phi, np.ones_like(tt)], axis=1)
    (au, bu, _), *_ = np.linalg.lstsq(basis, u[top], rcond=None)
    (ay, by, _), *_ = np.linalg.lstsq(basis, y[top], rcond=None)
    lag = math.degrees(math.atan2(bu, au) - math.atan2(by, ay))
    return float((lag + 180.0) % 360.0 - 180.0)


def setpoint_metrics(series: RunSeries, signal: Any, period_ticks: int, dt_s: float,
                     n_ticks: int) -> dict[str, Any]:
    """Fidelity of the received setpoint stream to the profile's signal, and setpoints missing."""
    n_sp = (n_ticks + period_ticks - 1) // period_ticks
    k = series.setpoint_index
    if k is None or n_sp == 0:
        return {}
    v = series.setpoint_tau_d_nm
    inside = (k >= 0) & (k < n_sp)
    if not np.any(inside):
        return {"setpoint_fidelity_max_nm": math.nan, "setpoints_missing": n_sp, "setpoints_missing_fraction": 1.0}
    ks = k[inside]
    t = (ks * period_ticks) * dt_s  # BenchFrames.setpoint_value: t = k * m * dt
    limit = _tau_d_frame_nm()
    expected = np.clip(np.asarray(signal.evaluate(t)[0], dtype=float), -limit, limit)
    missing = int(n_sp - np.unique(ks).size)
    return {"setpoint_fidelity_max_nm": float(np.max(np.abs(v[inside] - expected))),
            "setpoints_missing": missing, "setpoints_missing_fraction": missing / n_sp}


def step_effort_metrics(t: np.ndarray, tau_m: np.ndarray, t0_s: float, settling_s: float) -> dict[str, float]:
    """Zero-effort share over the step's transient and tau_m chatter in steady state (see module doc)."""
    if not math.isfinite(settling_s):
        return {"zero_effort_transient_fraction": math.nan, "tau_m_chatter_rms_nm": math.nan}
    ok = np.isfinite(tau_m)
    tr = ok & (t >= t0_s) & (t < t0_s + settling_s)
    ss = ok & (t >= t0_s + settling_s)
    zt = float(np.mean(tau_m[tr] == 0.0)) if np.any(tr) else math.nan
    ch = float(np.sqrt(np.mean((tau_m[ss] - np.mean(tau_m[ss])) ** 2))) if np.sum(ss) > 1 else math.nan
    return {"zero_effort_transient_fraction": zt, "tau_m_chatter_rms_nm": ch}


def compute_metrics(series: RunSeries, signal: Any, *, duration_s: float | None = None,
                    setpoint_period_ticks: int | None = None, dt_s: float | None = None) -> dict[str, Any]:
    """All metrics of one run. ``signal`` is the profile's tau_d signal (its ``type`` selects extras);
    with ``setpoint_period_ticks`` and ``dt_s`` (and ``duration_s``) the setpoint stream is checked
    against it too."""
    valid = np.isfinite(series.tau_d_nm)
    err = series.tau_s_nm[valid] - series.tau_d_nm[valid]
    m: dict[str, Any] = {"samples": int(valid.sum())}
    m.update(_err_stats(err, ""))
    if series.truth_t_s.size:
        m.update(_err_stats(series.truth_tau_s_nm - series.truth_tau_d_nm, "true_"))
    kind = getattr(signal, "type", None)
    t_from = float(getattr(signal, "t0_s", 0.0)) if kind == "step" else 0.0
    tau_m = series.tau_m_nm
    if kind == "step":
        offset = float(getattr(signal, "offset_nm", 0.0))
        m.update(step_metrics(series.t_s, series.tau_s_nm, t_from, offset, offset + float(signal.amplitude_nm)))
        m.update(step_effort_metrics(series.t_s, tau_m, t_from, m["settling_time_s"]))
    sel = (series.t_s >= t_from) & np.isfinite(tau_m)
    m["zero_effort_fraction"] = float(np.mean(tau_m[sel] == 0.0)) if np.any(sel) else math.nan
    has_cmd = np.isfinite(tau_m)
    m["saturated_fraction"] = float(np.mean(series.saturated[has_cmd])) if np.any(has_cmd) else math.nan
    m["ticks_without_command"] = int(np.sum(~has_cmd))
    if kind == "chirp":
        tv = series.t_s[valid]
        m.update(chirp_metrics(tv, series.tau_d_nm[valid], series.tau_s_nm[valid], signal))
    if setpoint_period_ticks and dt_s and duration_s is not None and signal is not None:
        n_ticks = int(round(duration_s / dt_s))
        m.update(setpoint_metrics(series, signal, setpoint_period_ticks, dt_s, n_ticks))
    return m
