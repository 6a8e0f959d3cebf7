"""Offline bench runs for the paper's figures: profile -> simulate (MCAP) -> judge, plus analysis.

Every run goes through the real offline bench (``bench.sim.offline.simulate``: plant, driver and
bench nodes exchanging DBC-encoded frames) and is judged from its recording alone
(``bench.report.judge.judge_recording``); the per-tick series are read back from the same MCAP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bench.control import RateEstimator, ResClfQp
from bench.driver.core import PARAMS
from bench.profiles import Profile, load_profile
from bench.recording.reader import read_recording
from bench.report.judge import Report, judge_recording, recording_codec, recording_profile, recording_series
from bench.report.series import RunSeries
from bench.sim.offline import simulate

#: Shortened runs for ``quick=True`` (tests): same signals, fewer seconds.
QUICK_OVERRIDES: dict[str, tuple[str, ...]] = {
    "sine": ("duration_s=1.0",),
    "square": ("duration_s=1.0",),
    "chirp": ("duration_s=2.0", "setpoint.signal.t1_s=2.0"),
    "chirp_ff": ("duration_s=2.0", "setpoint.signal.t1_s=2.0"),
    "weighted_sine": ("duration_s=2.0",),
    "hold_push": ("duration_s=2.4",),
}

KEYS = ("rms_error_nm", "max_error_nm", "p95_error_nm", "fraction_below_0p1_nm", "settling_time_s",
        "overshoot_pct", "bandwidth_hz", "bandwidth_lower_bound", "gain_min_db", "zero_effort_fraction",
        "saturated_fraction", "max_true_error_nm")


@dataclass
class Run:
    tag: str
    profile: Profile
    report: Report
    series: RunSeries
    path: Path

    def summary(self) -> dict[str, Any]:
        m = self.report.metrics
        out: dict[str, Any] = {"profile": self.profile.name, "recording": self.path.name,
                               "eps_inv": self.profile.controller.eps_inv,
                               "tau_max": _num(self.profile.controller.tau_max),
                               "feedforward": self.profile.controller.feedforward,
                               "duration_s": self.profile.duration_s}
        out.update({k: _num(m[k]) for k in KEYS if k in m})
        out["limits"] = [{"limit": str(r.limit), "value": _num(r.value), "passed": r.passed}
                         for r in self.report.results]
        out["passed"] = self.report.passed
        return out


def _num(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (np.floating, np.integer)):
        return _num(v.item())
    return v


def run(name: str, outdir: Path, tag: str, overrides: Sequence[str] = (), quick: bool = False) -> Run:
    """Simulate profile ``name`` (with overrides) into ``outdir/<tag>.mcap`` and judge it."""
    ov = list(QUICK_OVERRIDES.get(name, ())) if quick else []
    ov += list(overrides)
    profile = load_profile(name, overrides=ov)
    path = Path(outdir) / f"{tag}.mcap"
    simulate(profile, path)
    report = judge_recording(path)
    rec = read_recording(path)
    series = recording_series(rec, recording_profile(rec), recording_codec(rec))
    return Run(tag, profile, report, series, path)


# ------------------------------------------------------------------------------------------- Fig. 2
def clf_terms(r: Run) -> dict[str, np.ndarray]:
    """Recompute the driver's CLF terms offline from the recorded encoder samples.

    theta_delta is what the driver decoded (tau_s / k_model), its rate comes from a fresh
    ``RateEstimator`` run over the same samples from tick 0 (as the driver's), tau_d is the setpoint
    in effect at each tick; the feedforward terms are 0 (the profile's constant-tau_d controller).
    """
    c = r.profile.controller
    k = c.model.k_nm_per_rad
    theta = r.series.tau_s_nm / k
    est = RateEstimator(c.dt_s, c.rate_cutoff_hz)
    rate = np.array([est.update(float(th)) for th in theta])
    tau_d = np.nan_to_num(r.series.tau_d_nm, nan=0.0)
    tau_max = min(c.tau_max, PARAMS["TAU_MAX"].hi)  # what the driver was given
    qp = ResClfQp(c.model.J_kgm2, c.model.b_nms, k, c.eps, tau_max)
    res = qp.solve_batch(theta, rate, tau_d)
    return {"V": res.V, "psi0": res.psi0, "psi1": res.psi1, "tau_m": res.tau_m, "active": res.active}


def zero_effort_intervals(t: np.ndarray, tau_m: np.ndarray, t_from: float, dt: float) -> list[tuple[float, float]]:
    """Maximal runs of ticks with tau_m exactly 0 at or after ``t_from``: [(start, duration)]."""
    sel = (t >= t_from - 1e-12) & np.isfinite(tau_m)
    zero = np.zeros(len(t) + 2, dtype=bool)
    zero[1:-1] = sel & (tau_m == 0.0)
    d = np.diff(zero.astype(int))
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
    return [(float(t[s]), float((e - s) * dt)) for s, e in zip(starts, ends)]


def fig2_analysis(r: Run) -> dict[str, Any]:
    sig = r.profile.setpoint.signal
    t0 = float(sig.t0_s)
    dt = r.profile.controller.dt_s
    s = r.series
    ivs = zero_effort_intervals(s.t_s, s.tau_m_nm, t0, dt)
    # ignore the last interval if it runs to the end of the record (none expected: holding 5 N m
    # needs tau_m = k theta != 0)
    terms = clf_terms(r)
    after = (s.t_s >= t0) & np.isfinite(s.tau_m_nm)
    zero = after & (s.tau_m_nm == 0.0)
    n_zero = int(zero.sum())
    flag_inactive = int(np.sum(zero & ~s.active))
    psi_inactive = int(np.sum(zero & (terms["psi0"] <= 0.0)))
    # converse: where the constraint was inactive (psi0 <= 0 recomputed) did the driver send exactly 0?
    inactive = after & (terms["psi0"] <= 0.0)
    m = r.report.metrics
    final = float(sig.offset_nm) + float(sig.amplitude_nm)
    last = s.t_s >= s.t_s[-1] - 0.02
    settle = m.get("settling_time_s", math.nan)
    t_settle = t0 + (settle if math.isfinite(settle) else math.inf)
    trans = [(a, d) for a, d in ivs if a < t_settle]
    return {
        **r.summary(),
        "step_nm": float(sig.amplitude_nm),
        "peak_abs_tau_m_nm": float(np.nanmax(np.abs(s.tau_m_nm[after]))),
        "saturated_ticks": int(np.sum(s.saturated[after])),
        "zero_effort_intervals_transient": {
            "note": "intervals starting before the 2 % settling time (the transient of the paper's Fig. 2)",
            "count": len(trans),
            "total_s": float(sum(d for _, d in trans)),
            "longest_s": float(max((d for _, d in trans), default=0.0)),
            "intervals": [[a - t0, d] for a, d in trans],
        },
        "settling_time_s": _num(m.get("settling_time_s")),
        "converged": bool(math.isfinite(m.get("settling_time_s", math.nan))
                          and np.max(np.abs(s.tau_s_nm[last] - final)) <= 0.02 * abs(float(sig.amplitude_nm))),
        "final_abs_error_max_nm": float(np.max(np.abs(s.tau_s_nm[last] - final))),
        "zero_effort_intervals": {
            "note": "all intervals after the step, incl. the 1-2 tick zero phases of the steady-state "
                    "limit cycle driven by encoder quantization (one count = 0.0072 N m)",
            "count": len(ivs),
            "total_s": float(sum(d for _, d in ivs)),
            "longest_s": float(max((d for _, d in ivs), default=0.0)),
            "longest_start_s": float(max(ivs, key=lambda x: x[1])[0]) if ivs else None,
            "count_ge_1ms": sum(1 for _, d in ivs if d >= 1e-3),
        },
        "zero_effort_ticks": n_zero,
        "zero_ticks_with_active_flag_0": flag_inactive,
        "zero_ticks_with_psi0_le_0_offline": psi_inactive,
        "inactive_ticks_offline": int(inactive.sum()),
        "inactive_ticks_with_tau_m_0": int(np.sum(inactive & (s.tau_m_nm == 0.0))),
        "offline_qp_reproduces_tau_m_nm": float(np.nanmax(np.abs(terms["tau_m"][after] - s.tau_m_nm[after]))),
    }, terms


# ------------------------------------------------------------------------------------------- Fig. 3
def step_settling_ordered(rows: list[dict[str, Any]]) -> bool:
    """True if settling times strictly decrease as 1/eps increases."""
    pairs = sorted(((r["eps_inv"], r["settling_time_s"]) for r in rows), key=lambda x: x[0])
    ts = [p[1] for p in pairs]
    return all(a is not None for a in ts) and all(a > b for a, b in zip(ts, ts[1:]))
