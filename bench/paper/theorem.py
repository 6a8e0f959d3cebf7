r"""Theorem 1 (paper Sect. V): the full-order SEA model with the RES-CLF motor controller tracks the
rigid model up to O(eps).

Set-up (continuous-time approximation: exact states, no CAN, no encoders, no rate estimator, no
saturation, no zero-order hold; the controller is evaluated inside every RK4 stage, so the closed loop
is the ODE of the theorem integrated with a fine fixed step):

* plant: the weighted link, eqs. (37)-(38) (``plant_emulator.models.weighted_link``, default
  parameters: 10 lb at 1 ft, k = 300 N m/rad, J = 0.025 kg m^2, b = 1 N m s/rad);
* outer controller (43), the same for both models: the feedback-linearising PD (14) on
  ``y = q - q_ref(t)``, ``u_d = M (q_ref'' - Kp y - Kd y') + H(q, q')``, with a smooth reference
  ``q_ref(t) = A sin(2 pi f t)`` (so ``y'' = -Kp y - Kd y'`` on the rigid model (39));
* motor controller: the form of (44) with mu from the min-norm RES-CLF QP, i.e. ``ResClfQp``
  (closed form (36), Q = I) on the spring deflection
  ``q_m - q`` with ``tau_d = u_d`` and the feedforward ``tau_d_dot = d u_d/dt`` computed
  *analytically along the trajectory*: ``u_d' = M (q_ref''' - Kp y' - Kd y'') + m g l cos(q) q' +
  c_v q''`` with ``q''`` taken from the full-order model's own joint equation (37) at the current state
  (exact, no numerical differentiation, no noise). ``tau_d_ddot`` is set to 0: it would need ``q'''``,
  which depends on the motor torque being computed (an algebraic loop); its omission perturbs the
  error dynamics ``e'' = mu + w`` like the unmodelled ``-k q''`` term of (40) does, by a bounded ``w``.
* rigid model: ``plant_emulator.models.rigid_link`` (39) driven by the same ``u_d``.

Hypothesis gap (read before citing the slope as "Theorem 1 holds"): the theorem assumes
``mu_eps(z)`` in the set K-bar_eps(z) of (28) (a subset of K_eps(z), (20)), twice differentiable and
Lipschitz. The controller run here is the min-norm solution (36) of the motor QP: whenever the QP is
active (psi0 > 0) it puts mu on the boundary of the constraint of (35) and, as the review of issue 13
found, outside the set the theorem assumes; it is also only Lipschitz (a kink where the constraint
becomes active). So this study measures, empirically, that the *implemented* controller behaves as
the theorem predicts (max |y_full - y_rigid| shrinks like O(eps)); it is not an instance of the
theorem's hypotheses, and a slope near 1 is evidence, not a proof, for this controller.

Rig parameters: the paper gives no numbers for J, b, k; the defaults (k = 300 N m/rad, J = 0.025
kg m^2, b = 1 N m s/rad, ``bench.profiles.schema.Rig``) are this project's choice of a plausible
geared SEA, and only the 10 lb / 1 ft link is the paper's.

The run starts at rest, link hanging, spring relaxed (``tau_s = 0``) while ``u_d(0) != 0``: the
motor error ``e(0) = -u_d(0)`` is the boundary layer of Tikhonov's theorem, which is what makes the
O(eps) term of Theorem 1 appear. (With a consistent start ``e(0) = e'(0) = 0`` the difference is
smaller, see ``consistent_start``.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bench.control import ResClfQp
from plant_emulator.models import WeightedLinkParams

__all__ = ["TheoremConfig", "run_pair", "sweep"]


@dataclass(frozen=True)
class TheoremConfig:
    eps_inv: tuple[float, ...] = (100.0, 200.0, 400.0, 800.0, 1600.0)
    duration_s: float = 2.0
    dt_s: float = 1e-5
    ref_amplitude_rad: float = 0.3
    ref_freq_hz: float = 0.5
    kp: float = 25.0  # outer PD: omega_n = 5 rad/s, zeta = 1
    kd: float = 10.0
    consistent_start: bool = False
    feedforward: bool = True


def _ref(t: float, a: float, w: float) -> tuple[float, float, float, float]:
    s, c = math.sin(w * t), math.cos(w * t)
    return a * s, a * w * c, -a * w * w * s, -a * w * w * w * c


def _rk4(f: Callable[[float, tuple], tuple], t: float, x: tuple, h: float) -> tuple:
    """One classic RK4 step of ``x' = f(t, x)`` on tuples (float for float, as the loop needs)."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * h, tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k1)))
    k3 = f(t + 0.5 * h, tuple(xi + 0.5 * h * ki for xi, ki in zip(x, k2)))
    k4 = f(t + h, tuple(xi + h * ki for xi, ki in zip(x, k3)))
    return tuple(xi + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4) for xi, a1, a2, a3, a4 in zip(x, k1, k2, k3, k4))


def run_pair(eps_inv: float, cfg: TheoremConfig, p: WeightedLinkParams | None = None) -> dict:
    """Integrate the full-order closed loop and the rigid one side by side; return the differences."""
    p = p or WeightedLinkParams()
    J, b, k = p.J_kgm2, p.b_nms, p.k_nm_per_rad
    M = p.link_inertia_total_kgm2
    mgl = p.link_mass_kg * p.gravity_mps2 * p.link_length_m
    cv = p.joint_damping_nms
    if p.joint_coulomb_nm != 0.0:
        raise ValueError("theorem runs use a smooth H (joint_coulomb_nm = 0)")
    cmd = ResClfQp(J, b, k, 1.0 / eps_inv).command
    a, w = cfg.ref_amplitude_rad, 2.0 * math.pi * cfg.ref_freq_hz
    kp, kd, ff = cfg.kp, cfg.kd, cfg.feedforward

    def ud(t: float, q: float, qd: float) -> tuple[float, float, float]:
        r, rd, rdd, rddd = _ref(t, a, w)
        y, yd = q - r, qd - rd
        return M * (rdd - kp * y - kd * yd) + mgl * math.sin(q) + cv * qd, y, yd

    def f_full(t: float, x: tuple) -> tuple:
        q, qd, qm, qmd = x
        coupling = k * (qm - q) + b * (qmd - qd)
        qdd = (coupling - mgl * math.sin(q) - cv * qd) / M
        r, rd, rdd, rddd = _ref(t, a, w)
        y, yd = q - r, qd - rd
        u = M * (rdd - kp * y - kd * yd) + mgl * math.sin(q) + cv * qd
        if ff:
            u_dot = M * (rddd - kp * yd - kd * (qdd - rdd)) + mgl * math.cos(q) * qd + cv * qdd
        else:
            u_dot = 0.0
        tau_m = cmd(qm - q, qmd - qd, u, u_dot, 0.0)
        return qd, qdd, qmd, (tau_m - coupling) / J

    def f_rigid(t: float, x: tuple) -> tuple:
        q, qd = x
        u, _, _ = ud(t, q, qd)
        return qd, (u - mgl * math.sin(q) - cv * qd) / M

    xf: tuple = (0.0, 0.0, 0.0, 0.0)
    if cfg.consistent_start:
        u0, _, _ = ud(0.0, 0.0, 0.0)
        qdd0 = u0 / M  # rigid acceleration at rest with the spring at u0 (gravity 0 at q=0)
        u_dot0 = M * (_ref(0, a, w)[3] - kd * (qdd0 - _ref(0, a, w)[2])) + cv * qdd0 - M * kp * (0 - _ref(0, a, w)[1])
        xf = (0.0, 0.0, u0 / k, u_dot0 / k)  # e(0) = 0, e'(0) = 0 (motor rate gives tau_s' = u_d')
    out = _compare(f_full, f_rigid, ud, xf, cfg, k, lambda t: _ref(t, a, w)[0])
    return {"eps_inv": eps_inv, **out}


def _compare(f_full: Callable, f_rigid: Callable, ud: Callable, xf: tuple, cfg: TheoremConfig, k: float,
             ref: Callable[[float], float]) -> dict:
    """Step both loops over the run: the largest differences in y and y', the full loop's late torque
    error against u_d, and the rigid loop's own tracking error."""
    xr: tuple = (0.0, 0.0)
    h = cfg.dt_s
    n = int(round(cfg.duration_s / h))
    dq_max = dqd_max = 0.0
    e_max_late = 0.0
    t_late = 0.2 * cfg.duration_s
    y_rigid_max = 0.0
    for i in range(n):
        t = i * h
        xf = _rk4(f_full, t, xf, h)
        xr = _rk4(f_rigid, t, xr, h)
        dq = abs(xf[0] - xr[0])
        dqd = abs(xf[1] - xr[1])
        if dq > dq_max:
            dq_max = dq
        if dqd > dqd_max:
            dqd_max = dqd
        if t >= t_late:
            u, _y, _ = ud(t + h, xf[0], xf[1])
            e = abs(k * (xf[2] - xf[0]) - u)
            if e > e_max_late:
                e_max_late = e
        yr = abs(xr[0] - ref(t + h))
        if yr > y_rigid_max:
            y_rigid_max = yr
    return {
        "max_abs_y_diff_rad": dq_max,
        "max_abs_ydot_diff_rad_s": dqd_max,
        "max_abs_torque_error_late_nm": e_max_late,
        "max_abs_y_rigid_rad": y_rigid_max,
    }


def loglog_slope(eps_inv: list[float], values: list[float]) -> float:
    """Least-squares slope of log(value) against log(eps) (eps = 1/eps_inv)."""
    x = np.log(1.0 / np.asarray(eps_inv, dtype=float))
    y = np.log(np.asarray(values, dtype=float))
    return float(np.polyfit(x, y, 1)[0])


def sweep(cfg: TheoremConfig, p: WeightedLinkParams | None = None) -> dict:
    """Run every eps of ``cfg`` and fit the O(eps^s) slope of max |y_full - y_rigid|."""
    p = p or WeightedLinkParams()
    rows = [run_pair(e, cfg, p) for e in cfg.eps_inv]
    slope = loglog_slope([r["eps_inv"] for r in rows], [r["max_abs_y_diff_rad"] for r in rows])
    return {
        "setup": {
            "model": f"weighted link (37)-(38) vs rigid (39), 10 lb at 1 ft, k={p.k_nm_per_rad:g}, "
            f"J={p.J_kgm2:g}, b={p.b_nms:g}",
            "outer_controller": f"feedback-linearising PD on y=q-q_ref, Kp={cfg.kp}, Kd={cfg.kd}",
            "reference": f"q_ref = {cfg.ref_amplitude_rad} sin(2 pi {cfg.ref_freq_hz} t) rad",
            "motor_controller": "(44) with mu = min-norm ResClfQp (36) (not in the K-bar_eps of Theorem 1's "
            "hypothesis when active), Q=I, no saturation, tau_d=u_d, "
            + ("tau_d_dot analytic along the trajectory, tau_d_ddot=0" if cfg.feedforward else "no feedforward"),
            "integration": f"RK4, controller inside each stage, dt={cfg.dt_s:g} s, {cfg.duration_s:g} s, "
            "exact states (no CAN, no encoders)",
            "start": "consistent (e=e_dot=0)" if cfg.consistent_start else "at rest, spring relaxed (e(0)=-u_d(0))",
        },
        "rows": rows,
        "slope": slope,
    }
