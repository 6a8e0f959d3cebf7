"""CARE (17) and RES-CARE (22) for the CLF matrices; parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.control import ResClfQp, ResClfQpBatch, clf_matrices, p_eps
from bench.control.care import F, G
from bench.errors import ConfigError

Q_OTHER = [np.eye(2), np.diag([2.0, 1.0]), np.array([[3.0, 0.5], [0.5, 0.7]]), np.diag([1e3, 1e-2])]


def care_residual(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    return F.T @ P + P @ F - P @ G @ G.T @ P + Q


def res_care_residual(Pe: np.ndarray, Q: np.ndarray, eps: float) -> np.ndarray:
    Ie = np.diag([1.0 / eps, 1.0])
    return F.T @ Pe + Pe @ F - (1.0 / eps) * Pe @ G @ G.T @ Pe + (1.0 / eps) * Ie @ Q @ Ie


def scale(*terms: np.ndarray) -> float:
    return max(float(np.max(np.abs(t))) for t in terms)


def test_closed_form_identity() -> None:
    P, gamma = clf_matrices()
    s3 = math.sqrt(3.0)
    assert np.array_equal(P, np.array([[s3, 1.0], [1.0, s3]]))
    assert np.max(np.abs(care_residual(P, np.eye(2)))) < 1e-14
    assert gamma == pytest.approx(1.0 / np.linalg.eigvalsh(P)[-1], rel=1e-15)
    P2, g2 = clf_matrices(np.eye(2))
    assert np.array_equal(P2, P) and g2 == gamma


@pytest.mark.parametrize("Q", Q_OTHER)
def test_care_and_res_care(Q: np.ndarray) -> None:
    P, gamma = clf_matrices(Q)
    assert np.allclose(P, P.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    res = care_residual(P, Q)
    assert np.max(np.abs(res)) <= 1e-12 * scale(P, P @ P, Q)
    assert gamma == pytest.approx(np.linalg.eigvalsh(Q)[0] / np.linalg.eigvalsh(P)[-1], rel=1e-14)
    for inv_eps in (1.0, 700.0, 900.0, 1100.0, 1e4):
        eps = 1.0 / inv_eps
        Pe = p_eps(P, eps)
        Ie = np.diag([1.0 / eps, 1.0])
        assert np.allclose(Pe, Ie @ P @ Ie, rtol=1e-15, atol=0)
        r = res_care_residual(Pe, Q, eps)
        assert np.max(np.abs(r)) <= 1e-12 * scale(F.T @ Pe, Pe @ Pe / eps, Ie @ Q @ Ie / eps)
        # gamma P_eps <= I_eps Q I_eps (used in (23))
        assert np.linalg.eigvalsh(Ie @ Q @ Ie - gamma * Pe)[0] >= -1e-12 * scale(Ie @ Q @ Ie)
        ctl = ResClfQp(0.01, 0.5, 300.0, eps, 10.0, Q=Q)
        assert np.array_equal(ctl.P_eps, Pe) and ctl.gamma == gamma


def test_res_care_fails_for_wrong_matrix() -> None:
    # the residual test above can fail: a perturbed P does not solve the CARE
    P, _ = clf_matrices()
    assert np.max(np.abs(care_residual(P * (1 + 1e-6), np.eye(2)))) > 1e-7


@pytest.mark.parametrize(
    "Q", [[[1.0, 0.2], [0.1, 1.0]], [[1.0, 0.0], [0.0, -1.0]], [[1.0, 2.0], [2.0, 1.0]],
          [[np.nan, 0], [0, 1]], np.eye(3), "x"],
)
def test_bad_q(Q: object) -> None:
    with pytest.raises(ConfigError) as ei:
        clf_matrices(Q)
    assert ei.value.field == "Q"


@pytest.mark.parametrize("field", ["J", "b", "k", "eps"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_bad_params(field: str, value: float) -> None:
    kw = dict(J=0.01, b=0.5, k=300.0, eps=1e-3, tau_max=10.0)
    kw[field] = value
    with pytest.raises(ConfigError) as ei:
        ResClfQp(**kw)
    assert ei.value.field == field
    kw[field] = np.array([1.0, value])
    with pytest.raises(ConfigError) as ei:
        ResClfQpBatch(**kw)
    assert ei.value.field == field


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_bad_tau_max(value: float) -> None:
    with pytest.raises(ConfigError) as ei:
        ResClfQp(0.01, 0.5, 300.0, 1e-3, value)
    assert ei.value.field == "tau_max"
    assert ResClfQp(0.01, 0.5, 300.0, 1e-3, math.inf).tau_max == math.inf
