"""Tests of plant_emulator.integrator: RK4 order, zero-order hold, stage disturbances, batch == scalar."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from plant_emulator.disturbances import DisturbanceSet
from plant_emulator.errors import ModelError
from plant_emulator.integrator import rk4_step, simulate, step
from plant_emulator.models import LockedParams, WeightedLinkParams, locked_output, weighted_link

P = WeightedLinkParams(joint_coulomb_nm=0.1)
X0 = (0.3, 0.0, 0.32, 0.5)
U_M = 1.5


def _dist(t: float, q, q_dot):  # state- and time-dependent, smooth
    return 2.0 * math.sin(7.0 * t) - 4.0 * q - 0.3 * q_dot


def _reference(t_end: float) -> np.ndarray:
    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return weighted_link(t, x, (U_M, _dist(t, x[0], x[1])), P)

    sol = solve_ivp(rhs, (0.0, t_end), list(X0), method="DOP853", rtol=1e-13, atol=1e-13)
    assert sol.success
    return sol.y[:, -1]


def test_fourth_order_convergence_with_stage_disturbance() -> None:
    t_end = 0.2
    ref = _reference(t_end)
    errors = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        n = round(t_end / dt)
        _, x = simulate(weighted_link, X0, U_M, P, dt, n, disturbance=_dist)
        errors.append(np.max(np.abs(x[-1] - ref)))
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.7 < o < 4.3 for o in orders), (errors, orders)


def test_substeps_equal_smaller_ticks() -> None:
    a = rk4_step(weighted_link, 0.0, X0, U_M, P, 4e-4, substeps=4, disturbance=_dist)
    b = X0
    for i in range(4):
        b = rk4_step(weighted_link, i * 1e-4, b, U_M, P, 1e-4, disturbance=_dist)
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    assert a != rk4_step(weighted_link, 0.0, X0, U_M, P, 4e-4, substeps=1, disturbance=_dist)


def test_zero_order_hold_matches_exact_discretisation() -> None:
    p = LockedParams(J_kgm2=0.02, b_nms=0.5, k_nm_per_rad=200.0)
    A = np.array([[0.0, 1.0], [-p.k_nm_per_rad / p.J_kgm2, -p.b_nms / p.J_kgm2]])
    B = np.array([0.0, 1.0 / p.J_kgm2])
    dt = 2e-4
    M = expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * dt)
    Ad, Bd = M[:2, :2], M[:2, 2]
    u = np.random.default_rng(1).uniform(-5.0, 5.0, 300)  # a new torque every tick
    x_exact = np.zeros(2)
    x = (0.0, 0.0)
    for n in range(300):
        x = rk4_step(locked_output, n * dt, x, float(u[n]), p, dt, substeps=2)
        x_exact = Ad @ x_exact + Bd * u[n]
    np.testing.assert_allclose(x, x_exact, rtol=1e-8, atol=1e-12)
    assert abs(x_exact[0]) > 1e-4


def test_locked_model_does_not_evaluate_the_disturbance() -> None:
    def boom(t: float, q: float, q_dot: float) -> float:
        raise AssertionError("disturbance evaluated for a locked joint")

    p = LockedParams()
    assert rk4_step(locked_output, 0.0, (0.0, 0.0), 1.0, p, 2e-4, disturbance=boom) == rk4_step(
        locked_output, 0.0, (0.0, 0.0), 1.0, p, 2e-4
    )


def test_disturbance_seen_at_every_stage() -> None:
    calls: list[tuple[float, float]] = []

    def rec(t: float, q: float, q_dot: float) -> float:
        calls.append((t, q))
        return 0.0

    rk4_step(weighted_link, 1.0, (0.1, 1.0, 0.1, 1.0), 0.0, P, 0.01, substeps=2, disturbance=rec)
    assert [c[0] for c in calls] == pytest.approx([1.0, 1.0025, 1.0025, 1.005, 1.005, 1.0075, 1.0075, 1.01])
    assert len({c[1] for c in calls}) == 8  # each stage has its own state


def test_batch_equals_scalar() -> None:
    n_runs = 3
    k = np.array([150.0, 300.0, 600.0])
    pb = WeightedLinkParams(k_nm_per_rad=k, joint_coulomb_nm=0.05)
    dist = DisturbanceSet.from_specs(
        [
            {"type": "push", "t_s": 0.01, "peak_nm": 3.0, "duration_s": 0.02},
            {"type": "grab", "t_start_s": 0.02, "t_end_s": 0.05, "stiffness_nm_per_rad": 20.0,
             "damping_nms": 0.5, "hand_amplitude_rad": 0.2, "hand_freq_hz": 3.0, "hand_offset_rad": 0.1},
        ],
        0.06,
    )
    u = np.random.default_rng(2).uniform(-2, 2, (300, n_runs))
    x0 = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [0.11, 0.2, 0.28], [0.0, 0.0, 0.0]])
    _, xb = simulate(weighted_link, x0, u, pb, 2e-4, 300, substeps=2, disturbance=dist.torque)
    assert xb.shape == (301, 4, n_runs)
    for i in range(n_runs):
        pi = WeightedLinkParams(k_nm_per_rad=float(k[i]), joint_coulomb_nm=0.05)
        _, xs = simulate(weighted_link, tuple(x0[:, i]), list(u[:, i]), pi, 2e-4, 300, 2, dist.torque)
        np.testing.assert_allclose(xb[:, :, i], xs, rtol=1e-12, atol=1e-14)
    assert np.ptp(xb[-1, 0]) > 1e-3  # runs really differ


def test_scalar_step_returns_tuple_and_alias() -> None:
    x = rk4_step(locked_output, 0.0, [0.0, 0.0], 1.0, LockedParams(), 2e-4)
    assert isinstance(x, tuple) and len(x) == 2 and x[0] > 0.0
    assert step is rk4_step


def test_simulate_u_callable_and_shapes() -> None:
    p = LockedParams()
    t, x = simulate(locked_output, (0.0, 0.0), lambda n: 1.0 if n >= 5 else 0.0, p, 1e-3, 10)
    assert t.shape == (11,) and x.shape == (11, 2)
    assert np.all(x[:6] == 0.0) and x[6, 0] > 0.0
    with pytest.raises(ModelError, match="^u_of_tick: "):
        simulate(locked_output, (0.0, 0.0), [1.0, 2.0], p, 1e-3, 10)


@pytest.mark.parametrize("kw, field", [({"dt_s": 0.0}, "dt_s"), ({"dt_s": math.nan}, "dt_s"),
                                       ({"substeps": 0}, "substeps"), ({"substeps": 1.5}, "substeps")])
def test_invalid_step_args(kw: dict, field: str) -> None:
    args = {"dt_s": 1e-3, "substeps": 1, **kw}
    with pytest.raises(ModelError, match=rf"^{field}: "):
        rk4_step(locked_output, 0.0, (0.0, 0.0), 0.0, LockedParams(), args["dt_s"], args["substeps"])
