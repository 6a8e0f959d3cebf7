"""ResClfQp / ResClfQpBatch against OSQP, an independent matrix-form reference, and QP properties."""

from __future__ import annotations

import math
import warnings

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.control import TAU_QP_LIMIT, ClfResult, ResClfQp, ResClfQpBatch, clf_matrices
from bench.control.care import F, G
from bench.errors import ConfigError

SQRT3 = math.sqrt(3.0)
FIELDS = ("tau_m", "tau_qp", "V", "psi0", "psi1", "active", "saturated", "e", "e_dot")


def reference_psi(J, b, k, eps, gamma, P, th, thd, td, tdd, tddd):
    """psi0, psi1, V with matrix products (independent of the hand-expanded scalars)."""
    Ie = np.diag([1.0 / eps, 1.0])
    Pe = Ie @ P @ Ie
    z = np.array([k * th - td, k * thd - tdd])
    V = z @ Pe @ z
    lfv = z @ (F.T @ Pe + Pe @ F) @ z
    lgv = 2.0 * (z @ Pe @ G)[0]
    c = (k / J) * (b * thd + k * th) + tddd
    psi0 = lfv + gamma / eps * V - lgv * c
    psi1 = lgv * k / J
    scale = abs(lfv) + abs(gamma / eps * V) + abs(lgv * c)
    return psi0, psi1, V, scale


def random_problems(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    lu = lambda lo, hi: np.exp(rng.uniform(np.log(lo), np.log(hi), n))  # noqa: E731
    sgn = lambda: rng.choice([-1.0, 1.0], n)  # noqa: E731
    J, b, k = lu(1e-4, 1e-1), lu(1e-3, 10.0), lu(10.0, 1e4)
    eps = 1.0 / rng.uniform(100.0, 2000.0, n)
    tau_max = np.where(rng.random(n) < 0.2, np.inf, lu(0.5, 200.0))
    tq = lu(1e-4, 300.0)  # torque scale of the state
    td = sgn() * lu(1e-3, 100.0)
    th = (td + sgn() * tq) / k
    thd = sgn() * lu(1e-4, 1.0) * tq / (k * eps)
    tdd = sgn() * lu(1e-6, 1.0) * tq / eps * (rng.random(n) < 0.7)
    tddd = sgn() * lu(1e-6, 1.0) * tq / eps**2 * (rng.random(n) < 0.7)
    return dict(J=J, b=b, k=k, eps=eps, tau_max=tau_max, th=th, thd=thd, td=td, tdd=tdd, tddd=tddd)


def osqp_solve(psi0: np.ndarray, psi1: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """min sum tau_i^2 s.t. psi0_i + psi1_i tau_i <= 0, |tau_i| <= tau_max_i, one block-diagonal QP.

    Each CLF row is divided by |psi1_i| (the same half-line), which keeps OSQP well scaled.
    """
    n = psi0.size
    s = np.abs(psi1)
    A = sp.vstack([sp.diags(psi1 / s), sp.identity(n)], format="csc")
    tm = np.minimum(tau_max, 1e30)
    l = np.concatenate([np.full(n, -np.inf), -tm])
    u = np.concatenate([-psi0 / s, tm])
    prob = osqp.OSQP()
    prob.setup(P=sp.identity(n, format="csc") * 2.0, q=np.zeros(n), A=A, l=l, u=u,
               eps_abs=1e-10, eps_rel=1e-10, polishing=True, verbose=False, max_iter=100000)
    res = prob.solve(raise_error=False)
    assert res.info.status == "solved"
    return res.x


def test_against_osqp_and_reference() -> None:
    rng = np.random.default_rng(12345)
    n = 12000
    p = random_problems(rng, n)
    P, gamma = clf_matrices()
    tau = np.empty(n)
    psi0 = np.empty(n)
    psi1 = np.empty(n)
    results = []
    for i in range(n):
        ctl = ResClfQp(p["J"][i], p["b"][i], p["k"][i], p["eps"][i], p["tau_max"][i])
        r = ctl.solve(p["th"][i], p["thd"][i], p["td"][i], p["tdd"][i], p["tddd"][i])
        assert ctl.command(p["th"][i], p["thd"][i], p["td"][i], p["tdd"][i], p["tddd"][i]) == r.tau_m
        ref0, ref1, refv, scale = reference_psi(
            p["J"][i], p["b"][i], p["k"][i], p["eps"][i], gamma, P,
            p["th"][i], p["thd"][i], p["td"][i], p["tdd"][i], p["tddd"][i],
        )
        assert abs(r.psi0 - ref0) <= 1e-10 * scale
        assert r.psi1 == pytest.approx(ref1, rel=1e-12)
        assert r.V == pytest.approx(refv, rel=1e-9)
        tau[i], psi0[i], psi1[i] = r.tau_m, ref0, ref1
        results.append(r)
    tm = p["tau_max"]
    # feasibility of the box-constrained QP, decided from the reference psi
    infeasible = psi0 - np.abs(psi1) * tm > 1e-9 * np.abs(psi0)
    feasible = psi0 - np.abs(psi1) * tm < -1e-9 * np.abs(psi0)  # leave out the razor edge
    active = psi0 > 0
    sat = np.array([r.saturated for r in results])
    # the random set covers every regime
    assert (~active).sum() > 1000
    assert (active & feasible).sum() > 1000
    assert infeasible.sum() > 1000
    assert np.array_equal(sat[feasible | infeasible], infeasible[feasible | infeasible])

    x = osqp_solve(psi0[feasible], psi1[feasible], tm[feasible])
    err = np.abs(tau[feasible] - x)
    assert np.all(err <= 1e-6 * np.maximum(np.abs(x), 1e-3)), err.max()

    # infeasible: the bound wins, tau_m = clip(tau_qp) = the box end of least CLF violation
    qp = -psi0[infeasible] / psi1[infeasible]
    np.testing.assert_allclose(tau[infeasible], np.clip(qp, -tm[infeasible], tm[infeasible]),
                               rtol=1e-9, atol=0)
    viol = psi0[infeasible] + psi1[infeasible] * tau[infeasible]
    np.testing.assert_allclose(viol, psi0[infeasible] - np.abs(psi1[infeasible]) * tm[infeasible],
                               rtol=1e-6, atol=0)
    assert np.all(np.abs(tau[infeasible]) == tm[infeasible])

    # batch with per-run parameter arrays agrees elementwise
    batch = ResClfQpBatch(p["J"], p["b"], p["k"], p["eps"], p["tau_max"])
    br = batch.solve(p["th"], p["thd"], p["td"], p["tdd"], p["tddd"])
    for f in FIELDS:
        scalar = np.array([getattr(r, f) for r in results])
        got = getattr(br, f)
        if scalar.dtype == bool:
            assert np.array_equal(got, scalar), f
        else:
            np.testing.assert_allclose(got, scalar, rtol=1e-12, atol=0, err_msg=f)


def test_paper_closed_form_V_eq46() -> None:
    ctl = ResClfQp(0.01, 0.5, 300.0, 1.0 / 900.0)
    e, k, th, thd, td = 1.0 / 900.0, 300.0, 0.004, 0.3, 2.0
    r = ctl.solve(th, thd, td)
    v46 = SQRT3 / e**2 * (td - k * th) ** 2 + 2 / e * k * (-td + k * th) * thd + SQRT3 * k**2 * thd**2
    assert r.V == pytest.approx(v46, rel=1e-13)


params = st.fixed_dictionaries(dict(
    J=st.floats(1e-4, 1.0), b=st.floats(1e-3, 10.0), k=st.floats(1.0, 1e4),
    inv_eps=st.floats(10.0, 5000.0),
    tau_max=st.one_of(st.just(math.inf), st.floats(0.1, 1000.0)),
))
state = st.tuples(*(st.floats(-1e3, 1e3, allow_subnormal=False) for _ in range(5)))


@settings(max_examples=400, deadline=None)
@given(params, state)
def test_qp_properties(pr: dict, s: tuple) -> None:
    ctl = ResClfQp(pr["J"], pr["b"], pr["k"], 1.0 / pr["inv_eps"], pr["tau_max"])
    th, thd, td, tdd, tddd = s
    th, thd = th / pr["k"], thd / pr["k"]
    r = ctl.solve(th, thd, td, tdd, tddd)
    assert isinstance(r, ClfResult)
    assert ctl.command(th, thd, td, tdd, tddd) == r.tau_m
    assert r.active == (r.psi0 > 0)
    assert math.isfinite(r.tau_m) and math.isfinite(r.tau_qp)
    assert abs(r.tau_m) <= ctl.tau_max
    assert r.V >= 0.0
    if not r.active:
        assert r.tau_m == 0.0 and r.tau_qp == 0.0 and not r.saturated
        assert math.copysign(1.0, r.tau_m) == 1.0  # exactly +0.0
    elif not r.saturated:
        assert r.tau_m != 0.0
        assert r.tau_m == r.tau_qp
        assert math.copysign(1.0, r.tau_m) == -math.copysign(1.0, r.psi1)
        # active and unsaturated: the CLF constraint holds with equality
        assert abs(r.psi0 + r.psi1 * r.tau_m) <= 1e-12 * r.psi0
    else:
        assert abs(r.tau_m) == ctl.tau_max
        assert abs(r.tau_qp) > ctl.tau_max
        assert r.psi0 + r.psi1 * r.tau_m > 0  # infeasible: the bound wins
    b = ctl.solve_batch(np.array([th]), np.array([thd]), np.array([td]), tdd, tddd)
    for f in FIELDS:
        assert getattr(b, f)[0] == getattr(r, f) or (
            math.isnan(getattr(r, f)) and math.isnan(getattr(b, f)[0]))


def test_tau_d_derivatives_zero_is_paper_controller() -> None:
    ctl = ResClfQp(0.01, 0.5, 300.0, 1.0 / 900.0, 15.0)
    for th, thd, td in [(0.0, 0.0, 5.0), (0.01, -0.2, 1.0), (-0.003, 0.5, -2.0)]:
        r = ctl.solve(th, thd, td)
        # eq. (35)-(36) written with P_eps of (45) directly
        eps, k, J, b = 1.0 / 900.0, 300.0, 0.01, 0.5
        e, ed = k * th - td, k * thd
        lfv = 2 * (SQRT3 / eps**2 * e * ed + 1 / eps * ed * ed)
        lgv = 2 * (e / eps + SQRT3 * ed)
        psi0 = lfv + (1 / (1 + SQRT3)) / eps * r.V - k / J * lgv * (b * thd + k * th)
        assert r.psi0 == pytest.approx(psi0, rel=1e-9)
        qp = -psi0 / (k / J * lgv) if psi0 > 0 else 0.0
        assert r.tau_m == pytest.approx(max(-15.0, min(15.0, qp)), rel=1e-9)


@pytest.mark.parametrize("tau_max", [math.inf, 7.0])
def test_degenerate_psi1_small(tau_max: float) -> None:
    ctl = ResClfQp(0.01, 0.5, 300.0, 1.0 / 900.0, tau_max)
    # e = 0, tiny e_dot -> tiny psi1, but a huge tau_d_ddot makes psi0 > 0: |tau_qp| ~ 1e16 N m
    for ed_sign in (1.0, -1.0):
        r = ctl.solve(0.0, ed_sign * 1e-290, 0.0, 0.0, -1e20 * ed_sign)
        assert r.active and r.saturated
        assert r.psi0 >= TAU_QP_LIMIT * abs(r.psi1) > 0
        assert math.isfinite(r.tau_qp) and math.isfinite(r.tau_m)
        assert r.tau_qp == -math.copysign(TAU_QP_LIMIT, r.psi1)
        expect = 0.0 if tau_max == math.inf else -math.copysign(tau_max, r.psi1)
        assert r.tau_m == expect
        assert ctl.command(0.0, ed_sign * 1e-290, 0.0, 0.0, -1e20 * ed_sign) == expect
        b = ctl.solve_batch(np.array([0.0]), np.array([ed_sign * 1e-290]), np.array([0.0]), 0.0,
                            -1e20 * ed_sign)
        assert b.tau_m[0] == expect and b.tau_qp[0] == r.tau_qp and b.saturated[0]
    # exactly zero / NaN psi1: every torque violates equally -> 0.0
    assert ctl._degenerate(0.0) == (0.0, 0.0)
    assert ctl._degenerate(math.nan) == (0.0, 0.0)


def test_psi1_zero_line_is_not_active() -> None:
    # on p12 e + p22 e_dot = 0 the RES-CARE gives psi0 <= 0: zero torque, no division
    ctl = ResClfQp(0.01, 0.5, 300.0, 1.0 / 900.0)
    p12, p22 = ctl.P_eps[0, 1], ctl.P_eps[1, 1]
    for e in (1e-3, 1.0, 100.0):
        r = ctl.solve(0.0, (-p12 * e / p22) / 300.0, -e)
        assert abs(r.psi1) <= 1e-9 * abs(300.0 / 0.01 * p12 * e)
        assert r.psi0 < 0 and r.tau_m == 0.0


@pytest.mark.parametrize("tau_max", [math.inf, 50.0])
@pytest.mark.parametrize("mag", [1e50, 1e100, 1e150, 1e200, 1e300, 1.7e308])
def test_huge_inputs_finite(tau_max: float, mag: float) -> None:
    ctl = ResClfQp(0.01, 0.5, 300.0, 1.0 / 900.0, tau_max)
    rng = np.random.default_rng(int(math.log10(mag)))
    for _ in range(50):
        args = [float(a) for a in rng.choice([-1.0, 1.0], 5) * mag * rng.choice([0.0, 1e-3, 1.0], 5)]
        r = ctl.solve(*args)
        assert math.isfinite(r.tau_m) and math.isfinite(r.tau_qp), (args, r)
        assert abs(r.tau_m) <= tau_max
        assert ctl.command(*args) == r.tau_m
        b = ctl.solve_batch(*(np.array([a]) for a in args))
        assert b.tau_m[0] == r.tau_m


# ------------------------------------------------------------------ parameters, defaults, edges
_GOOD = dict(J=0.01, b=0.5, k=300.0, eps=1.0 / 900.0, tau_max=15.0)


@pytest.mark.parametrize("name, value, words", [
    ("J", 0.0, "J must be finite and > 0"), ("b", -1.0, "b must be finite and > 0"),
    ("k", math.inf, "k must be finite and > 0"), ("eps", "x", "eps must be a number"),
    ("J", None, "J must be a number"), ("tau_max", 0.0, "tau_max must be > 0 (inf allowed)"),
    ("tau_max", math.nan, "tau_max must be > 0 (inf allowed)"), ("tau_max", "big", "tau_max must be a number"),
])
def test_invalid_parameter_is_a_config_error_naming_it(name, value, words):
    with pytest.raises(ConfigError) as err:
        ResClfQp(**{**_GOOD, name: value})
    assert err.value.field == name and words in str(err.value)


@pytest.mark.parametrize("name, value, words", [
    ("J", [0.01, 0.0], "J must be finite and > 0"), ("k", [[300.0]], "k must be a scalar or 1-D, got shape (1, 1)"),
    ("b", "x", "b must be a number or a 1-D array of numbers"), ("eps", [math.inf], "eps must be finite and > 0"),
    ("tau_max", [1.0, 0.0], "tau_max must be > 0 (inf allowed)"),
])
def test_invalid_batch_parameter_is_a_config_error_naming_it(name, value, words):
    with pytest.raises(ConfigError) as err:
        ResClfQpBatch(**{**_GOOD, name: value})
    assert err.value.field == name and words in str(err.value)


@pytest.mark.parametrize("name", ["J", "b", "k", "eps", "tau_max"])
def test_batch_parameters_of_different_lengths_are_refused(name):
    params = {k: np.full(2, v) for k, v in _GOOD.items()}
    params[name] = np.full(3, _GOOD[name])
    with pytest.raises(ConfigError) as err:
        ResClfQpBatch(**params)
    assert err.value.field == "J" and str(err.value).endswith(" parameter arrays must have the same length")


def test_batch_accepts_infinite_tau_max_and_keeps_each_runs_p_eps():
    eps = np.array([1 / 700, 1 / 900, 1 / 1100])
    batch = ResClfQpBatch(0.01, 0.5, 300.0, eps, math.inf)
    for i, e in enumerate(eps):
        assert np.array_equal(batch.P_eps[i], ResClfQp(0.01, 0.5, 300.0, float(e)).P_eps)


def test_omitted_derivatives_are_zero():
    ctl = ResClfQp(**_GOOD)
    args = (0.004, -0.3, 2.0)
    assert ctl.command(*args) == ctl.command(*args, 0.0, 0.0) != ctl.command(*args, 1.0, 1.0)
    assert ctl.solve(*args) == ctl.solve(*args, 0.0, 0.0)
    a = [np.array([v]) for v in args]
    assert ctl.solve_batch(*a).tau_m[0] == ctl.solve_batch(*a, 0.0, 0.0).tau_m[0] == ctl.command(*args)
    batch = ResClfQpBatch(**_GOOD)
    assert batch.solve(*a).tau_m[0] == batch.solve(*a, 0.0, 0.0).tau_m[0] == ctl.command(*args)


def test_custom_q_is_used_by_the_batch_too():
    q = [[4.0, 0.5], [0.5, 1.0]]
    ctl, plain = ResClfQp(**_GOOD, Q=q), ResClfQp(**_GOOD)
    args = (0.004, -0.3, 2.0)
    assert ctl.solve(*args).V != plain.solve(*args).V
    a = [np.array([v]) for v in args]
    for b in (ctl.solve_batch(*a), ResClfQpBatch(**_GOOD, Q=q).solve(*a)):
        assert b.V[0] == ctl.solve(*args).V and b.tau_m[0] == ctl.solve(*args).tau_m


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_qp_solution_exactly_at_the_bound_is_not_saturated(sign):
    args = (sign * 0.02, 0.0, 0.0)  # 6 N m of spring torque to remove: the QP asks for a torque
    tau_qp = ResClfQp(**{**_GOOD, "tau_max": math.inf}).solve(*args).tau_qp
    ctl = ResClfQp(**{**_GOOD, "tau_max": abs(tau_qp)})
    r = ctl.solve(*args)
    assert r.tau_m == tau_qp and not r.saturated
    b = ctl.solve_batch(*(np.array([v]) for v in args))
    assert b.tau_m[0] == tau_qp and not b.saturated[0]


def test_batch_mixing_degenerate_and_regular_runs_matches_the_scalar_controller():
    ctl = ResClfQp(**{**_GOOD, "tau_max": 7.0})
    rows = [(0.0, 1e-290, 0.0, 0.0, -1e20), (0.0, -1e-290, 0.0, 0.0, 1e20), (0.004, -0.3, 2.0, 0.0, 0.0),
            (0.0, 0.0, 0.0, 0.0, 0.0)]
    b = ctl.solve_batch(*(np.array(col) for col in zip(*rows)))
    for i, row in enumerate(rows):
        r = ctl.solve(*row)
        assert (b.tau_m[i], b.tau_qp[i], bool(b.active[i]), bool(b.saturated[i])) == \
            (r.tau_m, r.tau_qp, r.active, r.saturated), i


def test_at_the_setpoint_nothing_is_active():
    r = ResClfQp(**_GOOD).solve(2.0 / 300.0, 0.0, 2.0)
    assert r.V == 0.0 and r.psi0 == 0.0 and not r.active and r.tau_m == 0.0


def test_huge_batch_inputs_raise_no_floating_point_warnings():
    batch = ResClfQpBatch(**_GOOD)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = batch.solve(np.array([1e300, -1e300]), np.array([1e300, 1e300]), np.array([1e300, 0.0]))
    assert np.all(np.isfinite(b.tau_m))
