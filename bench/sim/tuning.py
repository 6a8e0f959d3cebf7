"""The tuning rule of the baseline controllers, measured on the bench (``python -m bench.sim.tuning``).

Rule (:mod:`bench.control.baseline`): the PD loop is critically damped (zeta = 1) on the nominal locked
rig, with the natural frequency omega_n whose closed-loop -3 dB bandwidth equals the RES-CLF's at
1/eps = 900 on the same rig. Both bandwidths are measured on a chirp run of the bench (:func:`bandwidth_hz`: the
torque-tracking gain in fine log-spaced windows, finer than the report's ``bandwidth_hz`` bands), in one
vectorised batch
(:func:`bench.sim.batch.run_batch`): the RES-CLF reference and a grid of PD loops, each with the gains
:func:`bench.control.pd_gains` gives for its omega_n; omega_n is then interpolated (log-log) where
the PD bandwidth crosses the reference. ``pd_dob`` uses the same PD gains (the observer does nothing on
the nominal model) and a Q-filter at ``DOB_CUTOFF_PER_OMEGA_N`` times omega_n.

The measured omega_n is kept in :data:`bench.control.baseline.PD_OMEGA_N_RAD_S` (rounded to 10 rad/s);
tests/test_baselines.py re-measures it. Deterministic: no noise, no disturbance.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from bench.control import pd_gains
from bench.control.baseline import PD_OMEGA_N_RAD_S, PD_ZETA
from bench.profiles import Profile, load_profile_text
from bench.sim.batch import run_batch

#: the reference RES-CLF rate of the rule
REFERENCE_EPS_INV = 900.0

_CHIRP = """
name: tuning_chirp
description: Bandwidth measurement for the baseline tuning rule (bench.sim.tuning).
duration_s: {duration}
rig: {{kind: locked}}
controller: {{eps_inv: {eps_inv}, tau_max: 30.0, feedforward: false, rate_hz: 5000.0}}
setpoint:
  rate_hz: 5000.0
  signal: {{type: chirp, amplitude_nm: 1.0, f0_hz: {f0}, f1_hz: {f1}, t0_s: 0.0, t1_s: {duration},
           method: logarithmic}}
timeouts: {{setpoint_s: 0.05, encoder_s: 0.02, command_s: 0.02}}
"""


@dataclass(frozen=True)
class Tuning:
    """What :func:`measure` found."""

    reference_bandwidth_hz: float  # RES-CLF at 1/eps = REFERENCE_EPS_INV
    omega_n_grid: np.ndarray       # PD natural frequencies tried (rad/s)
    pd_bandwidth_hz: np.ndarray    # their measured bandwidths
    omega_n: float                 # where the PD bandwidth equals the reference (rad/s)


def chirp_profile(duration_s: float = 2.0, f0_hz: float = 5.0, f1_hz: float = 250.0) -> Profile:
    """The nominal locked rig under a 1 N m logarithmic chirp (no saturation, no noise)."""
    text = _CHIRP.format(duration=duration_s, eps_inv=REFERENCE_EPS_INV, f0=f0_hz, f1=f1_hz)
    return load_profile_text(text, source="<bench.sim.tuning>")


def measure(omega_n_grid: np.ndarray | None = None, duration_s: float = 2.0) -> Tuning:
    """Measure the RES-CLF reference bandwidth and the PD bandwidth over ``omega_n_grid`` (rad/s)."""
    grid = np.geomspace(250.0, 1500.0, 16) if omega_n_grid is None else np.asarray(omega_n_grid, dtype=float)
    base = chirp_profile(duration_s)
    m = base.controller.model
    sets: list[dict[str, object]] = [{}]
    for w in grid:
        kp, kd = pd_gains(m.J_kgm2, m.b_nms, m.k_nm_per_rad, float(w), PD_ZETA)
        sets.append({"controller.kind": "pd", "controller.pd.kp": kp, "controller.pd.kd": kd})
    res = run_batch(base, sets, keep_series=True)
    bw = np.array([bandwidth_hz(res.series(i), base) for i in range(res.n_runs)])
    ref, pd_bw = float(bw[0]), bw[1:]
    return Tuning(ref, grid, pd_bw, _crossing(grid, pd_bw, ref))


def bandwidth_hz(series: object, profile: Profile, cycles: float = 3.0) -> float:
    """The -3 dB bandwidth of a logarithmic chirp run, finely resolved: in consecutive windows of
    ``cycles`` chirp cycles each, tau_s is fitted (least squares) on tau_d and its quadrature
    ``tau_d_dot / (2 pi f(t))``; the gain is the fit's magnitude, and the first window centre where it
    drops below -3 dB, interpolated (log f) with the one before, is the bandwidth (f1 if it never drops)."""
    sig = profile.setpoint.signal
    t = series.t_s  # type: ignore[attr-defined]
    tau_d, tau_d_dot, _ = sig.evaluate(t)
    f0, f1, t1 = sig.f0_hz, sig.f1_hz, sig.t1_s  # type: ignore[attr-defined]
    lr = math.log(f1 / f0)
    f = f0 * np.exp(lr * np.clip(t, 0.0, t1) / t1)
    quad = tau_d_dot / (2.0 * math.pi * f)
    n_cycles = f0 * t1 * (f1 / f0 - 1.0) / lr
    edges = t1 / lr * np.log1p(np.arange(0.0, n_cycles, cycles) * lr / (f0 * t1))  # cycles(t) = k * cycles
    fc, gain = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        w = (t >= a) & (t < b)
        coef, *_ = np.linalg.lstsq(np.stack([tau_d[w], quad[w]], axis=1), series.tau_s_nm[w], rcond=None)  # type: ignore[attr-defined]
        fc.append(f0 * math.exp(lr * 0.5 * (a + b) / t1))
        gain.append(float(np.hypot(*coef)))
    g = 20.0 * np.log10(np.array(gain))
    below = np.nonzero(g < -3.0)[0]
    if not below.size:
        return float(f1)
    i = int(below[0])
    if i == 0:
        return float(fc[0])
    x0, x1 = math.log(fc[i - 1]), math.log(fc[i])
    return float(math.exp(x0 + (-3.0 - g[i - 1]) * (x1 - x0) / (g[i] - g[i - 1])))


def _crossing(grid: np.ndarray, bw: np.ndarray, ref: float) -> float:
    """omega_n where ``bw`` (increasing with it) reaches ``ref``, interpolated log-log; NaN if never."""
    above = np.nonzero(bw >= ref)[0]
    if not above.size or above[0] == 0:
        return math.nan
    i = int(above[0])
    x0, x1, y0, y1 = np.log(grid[i - 1]), np.log(grid[i]), np.log(bw[i - 1]), np.log(bw[i])
    return float(np.exp(x0 + (math.log(ref) - y0) * (x1 - x0) / (y1 - y0))) if y1 != y0 else float(grid[i])


def main(argv: list[str] | None = None) -> int:
    """Print the measurement and the rule's constant (the CLI of ``python -m bench.sim.tuning``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="chirp duration (s)")
    a = ap.parse_args(argv)
    t = measure(duration_s=a.duration)
    print(f"RES-CLF at 1/eps = {REFERENCE_EPS_INV:g}, nominal locked rig: bandwidth {t.reference_bandwidth_hz:.1f} Hz")
    for w, b in zip(t.omega_n_grid, t.pd_bandwidth_hz):
        print(f"  PD zeta {PD_ZETA:g}, omega_n {w:7.1f} rad/s: bandwidth {b:6.1f} Hz")
    print(f"omega_n for equal bandwidth: {t.omega_n:.1f} rad/s (bench.control.baseline.PD_OMEGA_N_RAD_S = "
          f"{PD_OMEGA_N_RAD_S:g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
