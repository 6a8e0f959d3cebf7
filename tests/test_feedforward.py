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

