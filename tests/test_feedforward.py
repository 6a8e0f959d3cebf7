"""Feedforward between setpoints: the driver tracks tau_d's Taylor expansion from the setpoint's time.

With feedforward on, tick n of a setpoint that arrived at tick n_k is controlled with
``tau_d + tau_d_dot s + tau_d_ddot s^2 / 2`` and ``tau_d_dot + tau_d_ddot s`` (s = (n - n_k) dt,
at most one setpoint period), in the scalar driver core and the vectorised batch alike.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.control import ResClfQp
from bench.driver.core import DriverConfig, DriverCore
from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.sim.batch import run_batch

CODEC = Codec.load()
DT = 1.0 / 5000.0
ID_CMD = CODEC.frame_id("MotorCommand", 1)
SP = (1.0, 10.0, 1000.0)  # exactly representable in the TorqueSetpoint frame


class Feed:
    """Correctly sequenced frames for one DriverCore (zero deflection: theta = rate = 0)."""

    def __init__(self, **cfg) -> None:
        self.d = DriverCore(CODEC, DriverConfig(**cfg))
        self.seq = self.c_enc = self.c_sp = 0
        out = self.d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, session=1), 0.0)
        self.session = frames.parse_session_grant(CODEC, out[0][1]).session
        self.d.on_frame(*self._sp(SP), 0.0)
        self.d.on_frame(*frames.driver_control(CODEC, "ENABLE", 1, session=self.session), 0.0)

    def _sp(self, v):
        f = frames.torque_setpoint(CODEC, *v, self.c_sp, session=self.session)
        self.c_sp += 1
        return f

    def setpoint(self, v=SP) -> list:
        return self.d.on_frame(*self._sp(v), self.seq * DT)

    def tick(self) -> list:
        f = frames.encoder_feedback(CODEC, self.seq, 0, 0, self.c_enc % 16)
        self.seq += 1
        self.c_enc += 1
        return self.d.on_frame(*f, self.seq * DT)


def tau_m(out) -> float | None:
    cmds = [frames.parse_motor_command(CODEC, data).tau_m_nm for fid, data in out if fid == ID_CMD]
    return cmds[0] if cmds else None


QP = ResClfQp(J=0.025, b=1.0, k=300.0, eps=1.0 / 900.0, tau_max=30.0)


def expected(age_ticks: int, ff: bool = True) -> float:
    tau, dot, ddot = SP
    if not ff:
        return round(QP.solve(0.0, 0.0, tau, 0.0, 0.0).tau_m, 3)
    s = age_ticks * DT
    return round(QP.solve(0.0, 0.0, tau + s * (dot + 0.5 * s * ddot), dot + s * ddot, ddot).tau_m, 3)


def test_lockstep_driver_extrapolates_over_the_setpoint_period():
    f = Feed(feedforward=True, lockstep_period_ticks=5)
    got = [tau_m(f.tick()) for _ in range(5)]
    f.setpoint()
    got += [tau_m(f.tick()) for _ in range(5)]
    assert got == pytest.approx([expected(a) for a in (0, 1, 2, 3, 4) * 2], abs=1e-9)
    assert len(set(got[:5])) == 5  # the command moves between setpoints
    # the encoder frame of tick 10 before setpoint 2 (held by the lockstep gate): s starts at 0 again
    assert f.tick() == [] and tau_m(f.setpoint()) == pytest.approx(expected(0), abs=1e-9)


def test_without_feedforward_tau_d_is_held():
    f = Feed(feedforward=False, lockstep_period_ticks=5)
    got = [tau_m(f.tick()) for _ in range(5)]
    assert got == pytest.approx([expected(0, ff=False)] * 5, abs=1e-9)


def test_realtime_extrapolation_is_capped_at_the_last_setpoint_interval():
    f = Feed(feedforward=True)  # no lockstep period: the driver learns the interval from the stream
    first = [tau_m(f.tick()) for _ in range(5)]
    assert first == pytest.approx([expected(0)] * 5, abs=1e-9)  # one setpoint seen: no interval yet
    f.setpoint()  # 5 ticks after the first
    got = [tau_m(f.tick()) for _ in range(9)]  # the stream stalls: s stops at 5 ticks
    assert got == pytest.approx([expected(a) for a in (0, 1, 2, 3, 4, 5, 5, 5, 5)], abs=1e-9)


def test_judged_tau_d_is_the_extrapolated_setpoint_with_feedforward():
    """With feedforward the error is measured against the tau_d the driver tracks (extrapolated); the
    batch's equality with the single offline runs, feedforward included, is tests/test_batch.py."""
    base = load_profile("chirp_ff", ["duration_s=0.05"])
    res = run_batch(base, [{}, {"controller.feedforward": False}], keep_series=True)
    on, off = res.series(0), res.series(1)
    assert not np.array_equal(on.tau_m_nm, off.tau_m_nm)
    m = res.profiles[0].setpoint_decimation
    n = np.arange(res.n_ticks)
    assert np.array_equal(off.tau_d_nm, res.tau_d_nm)  # held: setpoint k for ticks k*m .. k*m + m - 1
    held = np.repeat(res.tau_d_nm[::m], m)[: res.n_ticks]
    assert np.array_equal(on.tau_d_nm[n % m == 0], held[n % m == 0])
    assert np.max(np.abs(on.tau_d_nm - held)) > 0.004  # 4 ticks of a 2 N m, ~1 Hz chirp's slope


def test_chirp_ff_tracks_within_its_tightened_limits():
    """Holding tau_d between setpoints (the old driver) gave max 0.103 N m; the limit is now 0.05."""
    prof = load_profile("chirp_ff")
    lim = {lm.metric: lm.value for lm in prof.limits}
    assert lim["max_error_nm"] <= 0.05 and lim["rms_error_nm"] <= 0.02
    assert math.isfinite(lim["gain_max_db"])


# ---------------------------------------------------------------------------------------------
# chirp_ff's error floor, decomposed (issue 13: target max error <= 0.01 N m)
#
# One loop, one column per variant, the same arithmetic as the offline run (tested equal to it tick for
# tick below): setpoints as the driver decodes them, tau_d extrapolated as the driver and the judge do,
# the controller, the plant's RK4. A variant replaces the driver's measured angle (encoder counts) and/or
# its rate estimate (RateEstimator on that angle) by the plant's exact state, or holds tau_d.
# ---------------------------------------------------------------------------------------------
from bench.control import RateEstimator, ResClfQpBatch  # noqa: E402
from bench.report.series import tau_d_in_effect  # noqa: E402
from bench.session import BenchFrames  # noqa: E402
from plant_emulator.integrator import rk4_step  # noqa: E402
from plant_emulator.models import LockedParams, model_for  # noqa: E402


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
