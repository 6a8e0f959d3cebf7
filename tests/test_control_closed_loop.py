"""Closed loop on the locked SEA J th'' + b th' + k th = tau_m (eq. (30)), exact states, RK4.

The controller is evaluated at every RK4 stage (continuous feedback), so the integrated trajectory
is the closed loop of the paper up to O(h^4).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.control import ResClfQp

J, B, K = 0.01, 0.5, 300.0


def simulate(ctl: ResClfQp, tau_d, t_end: float, h: float, x0=(0.0, 0.0), feedforward=True):
    """Return t, theta, theta_dot, V, tau_d arrays; tau_d(t) -> (tau, tau_dot, tau_ddot)."""

    def f(t: float, th: float, thd: float) -> tuple[float, float]:
        td, tdd, tddd = tau_d(t)
        if not feedforward:
            tdd = tddd = 0.0
        u = ctl.command(th, thd, td, tdd, tddd)
        return thd, (u - B * thd - K * th) / J

    n = int(round(t_end / h))
    ts = np.arange(n + 1) * h
    th, thd = x0
    out = np.empty((n + 1, 2))
    out[0] = th, thd
    for i in range(n):
        t = ts[i]
        k1 = f(t, th, thd)
        k2 = f(t + h / 2, th + h / 2 * k1[0], thd + h / 2 * k1[1])
        k3 = f(t + h / 2, th + h / 2 * k2[0], thd + h / 2 * k2[1])
        k4 = f(t + h, th + h * k3[0], thd + h * k3[1])
        th += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        thd += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out[i + 1] = th, thd
    return ts, out[:, 0], out[:, 1]


@pytest.mark.parametrize("inv_eps", [700.0, 850.0, 1000.0, 1100.0])
@pytest.mark.parametrize("x0,step", [((0.0, 0.0), 5.0), ((0.01, -2.0), -3.0)])
def test_exponential_convergence_eq7(inv_eps: float, x0, step: float) -> None:
    ctl = ResClfQp(J, B, K, 1.0 / inv_eps)  # unsaturated
    const = lambda t: (step, 0.0, 0.0)  # noqa: E731
    rate = ctl.gamma * inv_eps
    t_end = 12.0 / rate
    ts, th, thd = simulate(ctl, const, t_end, h=2e-6, x0=x0)
    V = np.array([ctl.solve(a, b_, step).V for a, b_ in zip(th, thd)])
    bound = V[0] * np.exp(-rate * ts)
    assert np.all(V <= bound * (1 + 1e-6) + 1e-12 * V[0])
    assert V[-1] < 1e-4 * V[0]  # it really converged (12 time constants of V)
    # and the rate is not much faster than promised: the min-norm controller is lazy
    assert V[-1] > 1e-9 * V[0]
    # spring torque reaches the step
    assert abs(K * th[-1] - step) < 1e-2 * abs(step)


def test_feedforward_improves_tracking() -> None:
    ctl = ResClfQp(J, B, K, 1.0 / 900.0)
    A, w = 4.0, 2 * math.pi * 20.0
    sine = lambda t: (A * math.sin(w * t), A * w * math.cos(w * t), -A * w * w * math.sin(w * t))  # noqa: E731
    x0 = (0.0, A * w / K)  # start on the reference: e = e_dot = 0
    errs = {}
    for ff in (True, False):
        ts, th, thd = simulate(ctl, sine, 0.1, h=5e-6, x0=x0, feedforward=ff)
        e = K * th - A * np.sin(w * ts)
        errs[ff] = float(np.sqrt(np.mean(e[ts > 0.02] ** 2)))
    assert errs[False] > 1e-3 * A  # without feedforward there is a visible lag error
    assert errs[True] < 1e-3 * errs[False]
