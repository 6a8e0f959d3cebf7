"""chirp_ff's error floor, decomposed (issue 13: target max error <= 0.01 N m; figures in profiles/chirp_ff.yaml).

One loop, one column per variant, the same arithmetic as the offline run (tested equal to it tick for
tick): setpoints as the driver decodes them, tau_d extrapolated as the driver and the judge do, the
controller, the plant's RK4. A variant replaces the driver's measured angle (encoder counts) and/or its
rate estimate (RateEstimator on that angle) by the plant's exact state, or holds tau_d.
"""

from __future__ import annotations

import math

import numpy as np

from bench.control import RateEstimator, ResClfQpBatch
from bench.profiles import load_profile
from bench.protocol import Codec
from bench.report.series import tau_d_in_effect
from bench.session import BenchFrames
from bench.sim.batch import run_batch
from plant_emulator.integrator import rk4_step
from plant_emulator.models import LockedParams, model_for

CODEC = Codec.load()


def _decoded_setpoints(p) -> np.ndarray:
    """(n_setpoints, 3): TauD, TauDDot, TauDDdot of every setpoint as the driver decodes its frame."""
    bf = BenchFrames(CODEC, p)
    fid = CODEC.frame_id("TorqueSetpoint", 1)
    n_sp = -(-p.n_ticks // bf.setpoint_period_ticks)
    out = np.empty((n_sp, 3))
    for k in range(n_sp):
        s = CODEC.decode(fid, bf.setpoint(k)[1]).signals
        out[k] = (s["TauD"], s["TauDDot"], float(s["TauDDdot"]))
    return out


def chirp_ff_loop(exact_angle, exact_rate, hold=None, duration_s: float = 4.0):
    """Run chirp_ff's loop for each variant (column); return (tau_m, measured error, true error), each
    (n_ticks, n_variants): error = k theta - tau_d in effect, theta from the counts (measured) or exact."""
    p = load_profile("chirp_ff", [f"duration_s={duration_s}"])
    exact_angle, exact_rate = np.asarray(exact_angle), np.asarray(exact_rate)
    hold = np.zeros(exact_angle.size, bool) if hold is None else np.asarray(hold)
    nv, n_ticks, m, rate_hz = exact_angle.size, p.n_ticks, p.setpoint_decimation, p.controller.rate_hz
    c, r = p.controller, p.rig
    sp = _decoded_setpoints(p)
    qp = ResClfQpBatch(*(np.full(nv, v) for v in (c.model.J_kgm2, c.model.b_nms, c.model.k_nm_per_rad,
                                                  1.0 / c.eps_inv, c.tau_max)))
    params = LockedParams(r.J_kgm2, r.b_nms, r.k_nm_per_rad)
    f = model_for(params)
    est = RateEstimator(1.0 / rate_hz, c.rate_cutoff_hz)
    q = 2.0 * math.pi / r.encoders.counts_per_rev
    x = np.zeros((2, nv))
    out = np.empty((3, n_ticks, nv))
    for n in range(n_ticks):
        tau_d, dot, ddot = sp[n // m]
        age = np.where(hold, 0, n % m)
        tau_x = tau_d_in_effect(tau_d, dot, ddot, age, rate_hz)
        dot_x = np.where(hold, 0.0, dot + age * (1.0 / rate_hz) * ddot)
        theta_meas = np.floor(x[0] / q + 0.5) * q
        theta = np.where(exact_angle, x[0], theta_meas)
        rate = est.update(theta)
        rate = np.where(exact_rate, x[1], rate)
        u = np.rint(qp.solve(theta, rate, tau_x, dot_x, np.where(hold, 0.0, ddot)).tau_m / 0.001) * 0.001
        out[:, n] = u, c.model.k_nm_per_rad * theta_meas - tau_x, r.k_nm_per_rad * x[0] - tau_x
        x = rk4_step(f, n / rate_hz, x, u, params, 1.0 / rate_hz, r.substeps, None)
    return out[0], out[1], out[2]


def test_floor_loop_is_the_offline_run_tick_for_tick():
    """The decomposition's loop with the driver's own measurements is the shipped offline run."""
    tau_m, err, _true = chirp_ff_loop([False], [False], duration_s=0.5)
    ref = run_batch(load_profile("chirp_ff", ["duration_s=0.5"]), [{}], keep_series=True).series(0)
    assert np.array_equal(np.round(tau_m[:, 0], 3), np.round(ref.tau_m_nm, 3))
    assert np.allclose(err[:, 0], ref.tau_s_nm - ref.tau_d_nm, atol=1e-12)


def test_chirp_ff_floor_decomposition():
    """Exact states meet the issue's 0.01 N m (the extrapolation is not the floor); holding tau_d does not
    (positive control); the quantised angle alone costs about one count (7.2 mN m); the rate estimate of the
    quantised angle is what brings the shipped run to ~0.03 N m (figures: profiles/chirp_ff.yaml)."""
    #            exact  hold   angle  rate   shipped
    ea = np.array([True, True, False, True, False])
    er = np.array([True, True, True, False, False])
    hold = np.array([False, True, False, False, False])
    _tau_m, meas, true = chirp_ff_loop(ea, er, hold)
    mx_meas, mx_true = np.abs(meas).max(axis=0), np.abs(true).max(axis=0)
    assert mx_true[0] <= 0.01                      # measured 0.0054 N m (exact states, extrapolated)
    assert mx_true[1] > 0.05                       # 0.107 holding tau_d between setpoints
    assert mx_true[2] <= 0.01 < mx_meas[2] <= 0.012  # exact rate, counts: 0.0083 true, 0.0110 read
    assert mx_true[3] <= 0.025                     # exact angle, estimated rate (its lag): 0.0200
    assert mx_true[4] >= 0.025                     # both as shipped: 0.0290 true, 0.0316 read
