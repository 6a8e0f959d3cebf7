"""Tests of plant_emulator.models: equilibria, natural frequencies, gravity, rigid limit, batch, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_emulator.errors import ModelError
from plant_emulator.integrator import simulate
from plant_emulator.models import (
    COULOMB_VELOCITY_SCALE_RAD_S,
    LockedParams,
    WeightedLinkParams,
    equilibrium_state,
    joint_state,
    locked_output,
    model_for,
    motor_angle,
    n_states,
    rigid_link,
    spring_torque,
    weighted_link,
)


def _zero_crossing_period(t: np.ndarray, y: np.ndarray) -> float:
    """Mean period from upward zero crossings (linear interpolation)."""
    idx = np.nonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))[0]
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    assert len(tc) >= 3
    return float(np.mean(np.diff(tc)))


def test_documented_defaults() -> None:
    p = LockedParams()
    assert (p.J_kgm2, p.b_nms, p.k_nm_per_rad) == (0.025, 1.0, 300.0)
    w = WeightedLinkParams()
    assert w.link_mass_kg == pytest.approx(10 * 0.45359237, abs=1e-3)
    assert w.link_length_m == pytest.approx(0.3048)
    assert w.link_inertia_total_kgm2 == pytest.approx(4.536 * 0.3048**2)


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (LockedParams, "J_kgm2", 0.0),
        (LockedParams, "k_nm_per_rad", -1.0),
        (LockedParams, "b_nms", -0.1),
        (LockedParams, "b_nms", math.nan),
        (LockedParams, "J_kgm2", math.inf),
        (LockedParams, "k_nm_per_rad", "300"),
        (WeightedLinkParams, "link_mass_kg", -1.0),
        (WeightedLinkParams, "link_length_m", math.nan),
        (WeightedLinkParams, "joint_coulomb_nm", -0.5),
        (WeightedLinkParams, "link_inertia_kgm2", -1e-3),
        (WeightedLinkParams, "joint_damping_nms", -1.0),
        (WeightedLinkParams, "gravity_mps2", -9.8),
    ],
)
def test_invalid_params_name_the_field(cls: type, field: str, value: object) -> None:
    with pytest.raises(ModelError, match=rf"^{field}: "):
        cls(**{field: value})


def test_zero_total_link_inertia_rejected() -> None:
    with pytest.raises(ModelError, match="link_inertia_kgm2"):
        WeightedLinkParams(link_mass_kg=0.0, link_inertia_kgm2=0.0)


def test_array_params_validated_elementwise() -> None:
    with pytest.raises(ModelError, match="^k_nm_per_rad: "):
        LockedParams(k_nm_per_rad=np.array([300.0, -1.0]))


def test_locked_equilibrium_and_tau_ext_ignored() -> None:
    p = LockedParams()
    x = equilibrium_state(p, 6.0)
    assert x == pytest.approx((6.0 / 300.0, 0.0))
    assert spring_torque(x, p) == pytest.approx(6.0)
    assert locked_output(0.0, x, (6.0, 0.0), p) == pytest.approx((0.0, 0.0), abs=1e-12)
    # away from equilibrium the acceleration follows eq. (30)
    x1 = (0.01, 0.2)
    dx = locked_output(0.0, x1, (1.0, 50.0), p)
    assert dx[1] == pytest.approx((1.0 - 1.0 * 0.2 - 300.0 * 0.01) / 0.025)
    assert locked_output(0.0, x1, (1.0, 0.0), p) == dx


def test_locked_undamped_period_and_energy() -> None:
    p = LockedParams(J_kgm2=0.01, b_nms=0.0, k_nm_per_rad=100.0)  # omega = 100 rad/s
    t, x = simulate(locked_output, (0.01, 0.0), 0.0, p, 1e-4, 2000)
    period = _zero_crossing_period(t, x[:, 0])
    assert period == pytest.approx(2 * math.pi / 100.0, rel=1e-4)
    energy = 0.5 * p.J_kgm2 * x[:, 1] ** 2 + 0.5 * p.k_nm_per_rad * x[:, 0] ** 2
    assert np.max(np.abs(energy / energy[0] - 1.0)) < 1e-6


def test_locked_damping_dissipates() -> None:
    p = LockedParams(J_kgm2=0.01, b_nms=0.2, k_nm_per_rad=100.0)
    t, x = simulate(locked_output, (0.01, 0.0), 0.0, p, 1e-4, 2000)
    energy = 0.5 * p.J_kgm2 * x[:, 1] ** 2 + 0.5 * p.k_nm_per_rad * x[:, 0] ** 2
    assert np.all(np.diff(energy) <= 1e-15)
    assert energy[-1] < 0.05 * energy[0]  # exp(-b/J t) = exp(-4)


@pytest.mark.parametrize("q", [0.3, -0.3, 1.2])
def test_weighted_link_gravity_pulls_down(q: float) -> None:
    p = WeightedLinkParams()
    dx = weighted_link(0.0, (q, 0.0, q, 0.0), (0.0, 0.0), p)
    mgl = p.link_mass_kg * p.gravity_mps2 * p.link_length_m
    assert dx[1] == pytest.approx(-mgl * math.sin(q) / p.link_inertia_total_kgm2)
    assert math.copysign(1.0, dx[1]) == -math.copysign(1.0, q)
    assert dx[3] == 0.0  # relaxed spring: motor not accelerated


def test_weighted_link_spring_and_external_torque_signs() -> None:
    p = WeightedLinkParams(gravity_mps2=0.0, joint_damping_nms=0.0)
    dx = weighted_link(0.0, (0.0, 0.0, 0.01, 0.0), (0.0, 0.0), p)
    assert dx[1] == pytest.approx(3.0 / p.link_inertia_total_kgm2)  # spring pushes the link forward
    assert dx[3] == pytest.approx(-3.0 / p.J_kgm2)  # and the motor back
    dx2 = weighted_link(0.0, (0.0, 0.0, 0.0, 0.0), (0.0, 2.0), p)
    assert dx2[1] == pytest.approx(2.0 / p.link_inertia_total_kgm2)
    dx3 = weighted_link(0.0, (0.0, 0.0, 0.0, 0.0), (2.0, 0.0), p)
    assert dx3[3] == pytest.approx(2.0 / p.J_kgm2) and dx3[1] == 0.0


def test_weighted_link_coulomb_is_smooth_tanh() -> None:
    p0 = WeightedLinkParams(gravity_mps2=0.0, joint_damping_nms=0.0)
    p1 = WeightedLinkParams(gravity_mps2=0.0, joint_damping_nms=0.0, joint_coulomb_nm=0.5)
    v = COULOMB_VELOCITY_SCALE_RAD_S
    x = (0.0, v, 0.0, v)
    diff = weighted_link(0.0, x, (0.0, 0.0), p0)[1] - weighted_link(0.0, x, (0.0, 0.0), p1)[1]
    assert diff * p1.link_inertia_total_kgm2 == pytest.approx(0.5 * math.tanh(1.0))
    assert weighted_link(0.0, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0), p1)[1] == 0.0


def test_weighted_link_equilibrium() -> None:
    p = WeightedLinkParams()
    mgl = p.gravity_torque_max_nm
    for tau in (0.0, 5.0, -9.0, mgl):
        x = equilibrium_state(p, tau)
        assert x[0] == pytest.approx(math.asin(tau / mgl))
        assert spring_torque(x, p) == pytest.approx(tau)
        assert weighted_link(0.0, x, (tau, 0.0), p) == pytest.approx((0.0,) * 4, abs=1e-10)
    with pytest.raises(ModelError, match="^tau_s_nm: "):
        equilibrium_state(p, 1.01 * mgl)


def test_equilibrium_batch() -> None:
    p = WeightedLinkParams(k_nm_per_rad=np.array([100.0, 300.0, 1000.0]))
    tau = np.array([1.0, -2.0, 3.0])
    x = equilibrium_state(p, tau)
    assert x.shape == (4, 3)
    for i in range(3):
        xi = equilibrium_state(WeightedLinkParams(k_nm_per_rad=float(p.k_nm_per_rad[i])), float(tau[i]))
        np.testing.assert_allclose(x[:, i], xi, rtol=1e-15, atol=0)


def test_pendulum_small_angle_frequency_with_stiff_spring() -> None:
    # A very stiff spring makes motor and link one rigid pendulum of inertia M + J.
    p = WeightedLinkParams(k_nm_per_rad=1e5, b_nms=0.0, joint_damping_nms=0.0)
    q0 = 0.02
    t, x = simulate(weighted_link, (q0, 0.0, q0, 0.0), 0.0, p, 1e-4, 50000)
    omega = math.sqrt(p.gravity_torque_max_nm / (p.link_inertia_total_kgm2 + p.J_kgm2))
    assert _zero_crossing_period(t, x[:, 0]) == pytest.approx(2 * math.pi / omega, rel=2e-3)


def _q_error_full_vs_rigid(k: float) -> float:
    # Open loop, the quasi-steady state of (37)-(38) is the rigid model (39) with the motor inertia
    # riding on the link: M + J. The difference left is the spring compliance alone.
    p = WeightedLinkParams(k_nm_per_rad=k, b_nms=2.0)
    p_rigid = WeightedLinkParams(link_inertia_kgm2=p.J_kgm2)

    def u(t: float) -> float:
        return 2.0 + 3.0 * math.sin(2.0 * t)

    def full(t: float, x: np.ndarray) -> np.ndarray:
        return weighted_link(t, x, (u(t), 0.0), p)

    def rigid(t: float, x: np.ndarray) -> np.ndarray:
        return rigid_link(t, x, (u(t), 0.0), p_rigid)

    t_eval = np.linspace(0.0, 2.0, 401)
    kw = dict(method="Radau", t_eval=t_eval, rtol=1e-9, atol=1e-11)
    a = solve_ivp(full, (0.0, 2.0), [0.0, 0.0, 0.0, 0.0], **kw)
    r = solve_ivp(rigid, (0.0, 2.0), [0.0, 0.0], **kw)
    assert a.success and r.success
    assert np.max(np.abs(r.y[0])) > 0.3  # the link really moves
    return float(np.max(np.abs(a.y[0] - r.y[0])))


def test_rigid_limit_of_full_order_model() -> None:
    err_stiff = _q_error_full_vs_rigid(1e5)
    err_soft = _q_error_full_vs_rigid(10.0)
    assert err_stiff < 1e-4
    assert err_soft > 100 * err_stiff


def test_models_batch_equals_scalar() -> None:
    rng = np.random.default_rng(3)
    n = 5
    kw = dict(
        J_kgm2=rng.uniform(0.01, 0.05, n),
        k_nm_per_rad=rng.uniform(100, 500, n),
        link_mass_kg=rng.uniform(1, 5, n),
        joint_coulomb_nm=rng.uniform(0, 0.3, n),
    )
    pb = WeightedLinkParams(**kw)
    x = rng.normal(size=(4, n))
    u = (rng.normal(size=n), rng.normal(size=n))
    dx = weighted_link(0.0, x, u, pb)
    assert isinstance(dx, np.ndarray) and dx.shape == (4, n)
    lb = LockedParams(J_kgm2=kw["J_kgm2"], k_nm_per_rad=kw["k_nm_per_rad"])
    dl = locked_output(0.0, x[:2], u, lb)
    dr = rigid_link(0.0, x[:2], u, pb)
    for i in range(n):
        pi = WeightedLinkParams(**{k: float(v[i]) for k, v in kw.items()})
        li = LockedParams(J_kgm2=float(kw["J_kgm2"][i]), k_nm_per_rad=float(kw["k_nm_per_rad"][i]))
        xi = tuple(float(v) for v in x[:, i])
        ui = (float(u[0][i]), float(u[1][i]))
        np.testing.assert_allclose(dx[:, i], weighted_link(0.0, xi, ui, pi), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(dl[:, i], locked_output(0.0, xi[:2], ui, li), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(dr[:, i], rigid_link(0.0, xi[:2], ui, pi), rtol=1e-13, atol=1e-13)
        assert spring_torque(x, pb)[i] == pytest.approx(spring_torque(xi, pi), rel=1e-14)


def test_scalar_path_returns_tuples_of_floats() -> None:
    dx = weighted_link(0.0, [0.1, 0.0, 0.1, 0.0], (0.0, 0.0), WeightedLinkParams())
    assert isinstance(dx, tuple) and all(isinstance(v, float) for v in dx)


def test_helpers() -> None:
    lp, wp = LockedParams(), WeightedLinkParams()
    assert n_states(lp) == 2 and n_states(wp) == 4
    assert model_for(lp) is locked_output and model_for(wp) is weighted_link
    with pytest.raises(ModelError, match="^p: "):
        model_for(object())  # type: ignore[arg-type]
    xl, xw = (0.02, 0.5), (0.1, 0.2, 0.13, 0.4)
    assert joint_state(xl) == (0.0, 0.0) and joint_state(xw) == (0.1, 0.2)
    assert motor_angle(xl) == 0.02 and motor_angle(xw) == 0.13
    assert spring_torque(xw, wp) == pytest.approx(300.0 * 0.03)
    q, qd = joint_state(np.zeros((2, 3)))
    assert q.shape == (3,) and not q.any()
    with pytest.raises(ModelError, match="^x: "):
        motor_angle((1.0, 2.0, 3.0))


@pytest.mark.parametrize("params", [
    LockedParams(),
    WeightedLinkParams(),
    WeightedLinkParams(joint_coulomb_nm=0.3, joint_damping_nms=0.05, link_inertia_kgm2=0.01),
], ids=["locked", "weighted_link", "weighted_link_coulomb"])
def test_the_folded_scalar_model_is_bit_identical_to_the_generic_one(params) -> None:
    """The emulator's per-run model (parameters folded in once) gives exactly the generic model's
    numbers: the lockstep, offline and batch runs stay equal frame for frame."""
    from plant_emulator.models import model_for, scalar_model_for

    generic, folded = model_for(params), scalar_model_for(params)
    assert folded is not generic and folded.joint_indices == generic.joint_indices
    rng = np.random.default_rng(7)
    n = 2 if isinstance(params, LockedParams) else 4
    for _ in range(2000):
        x = tuple(float(v) for v in rng.normal(0.0, 2.0, n))
        u = (float(rng.normal(0.0, 5.0)), float(rng.normal(0.0, 2.0)))
        assert tuple(folded(0.1, x, u, params)) == tuple(generic(0.1, x, u, params)), (x, u)
