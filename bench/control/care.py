"""CLF matrices of the RES-CLF construction (paper Sec. III, eqs. (17)-(22), (45)).

The error dynamics of the SEA torque output are the double integrator

    z_dot = F z + G mu,   F = [[0, 1], [0, 0]],   G = [[0], [1]]          (16), (34)

``P`` solves the CARE (17) ``F^T P + P F - P G G^T P + Q = 0``; for ``Q = I`` its closed form is
``P = [[sqrt3, 1], [1, sqrt3]]`` (45). ``P_eps = I_eps P I_eps`` with ``I_eps = diag(1/eps, 1)``
solves the RES-CARE (22) and ``V_eps(z) = z^T P_eps z`` is a RES-CLF with
``c3 = gamma = lambda_min(Q) / lambda_max(P)`` (21).

Pure functions, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from bench.errors import ConfigError

__all__ = ["F", "G", "SQRT3", "clf_matrices", "p_eps", "validate_q"]

SQRT3 = math.sqrt(3.0)
F = np.array([[0.0, 1.0], [0.0, 0.0]])
G = np.array([[0.0], [1.0]])

_P_IDENTITY = np.array([[SQRT3, 1.0], [1.0, SQRT3]])
# eigenvalues of [[s, 1], [1, s]] are s -+ 1, so lambda_max(P) = sqrt3 + 1 and, with Q = I,
# gamma = 1 / (1 + sqrt3) exactly (to rounding).
_GAMMA_IDENTITY = 1.0 / (1.0 + SQRT3)


def validate_q(Q: object, field: str = "Q") -> np.ndarray | None:
    """Return ``Q`` as a 2x2 float array (or None for the default identity).

    Raises:
        ConfigError: if Q is not a finite, symmetric, positive definite 2x2 matrix.
    """
    if Q is None:
        return None
    try:
        q = np.array(Q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"Q must be a 2x2 numeric matrix ({exc})", field=field) from None
    if q.shape != (2, 2):
        raise ConfigError(f"Q must be 2x2, got shape {q.shape}", field=field)
    if not np.all(np.isfinite(q)):
        raise ConfigError("Q must be finite", field=field)
    if q[0, 1] != q[1, 0]:
        raise ConfigError("Q must be symmetric", field=field)
    if not (q[0, 0] > 0.0 and q[0, 0] * q[1, 1] - q[0, 1] * q[1, 0] > 0.0):
        raise ConfigError("Q must be positive definite", field=field)
    return q


def clf_matrices(Q: object = None) -> tuple[np.ndarray, float]:
    """Solve the CARE (17) and return ``(P, gamma)``.

    Args:
        Q: symmetric positive definite 2x2 weight; ``None`` or the exact identity use the
            closed form (45) ``P = [[sqrt3, 1], [1, sqrt3]]``; any other Q is solved with
            ``scipy.linalg.solve_continuous_are(F, G, Q, R=1)``.

    Returns:
        ``P`` (2x2, symmetric positive definite, a fresh array) and
        ``gamma = lambda_min(Q) / lambda_max(P)`` (21).

    Raises:
        ConfigError: if Q is invalid.
    """
    q = validate_q(Q)
    if q is None or np.array_equal(q, np.eye(2)):
        return _P_IDENTITY.copy(), _GAMMA_IDENTITY
    p = scipy.linalg.solve_continuous_are(F, G, q, np.array([[1.0]]))
    p = 0.5 * (p + p.T)  # symmetrise the solver's rounding
    lam_q = np.linalg.eigvalsh(q)
    lam_p = np.linalg.eigvalsh(p)
    if not (np.all(np.isfinite(p)) and lam_p[0] > 0.0):
        raise ConfigError("CARE has no positive definite solution for this Q", field="Q")
    return p, float(lam_q[0] / lam_p[-1])


def p_eps(P: np.ndarray, eps: float) -> np.ndarray:
    """Return ``P_eps = I_eps P I_eps`` with ``I_eps = diag(1/eps, 1)`` (18).

    Entry-wise: ``[[P11/eps^2, P12/eps], [P21/eps, P22]]``.

    Raises:
        ConfigError: if eps is not finite and > 0.
    """
    if not (isinstance(eps, (int, float, np.floating, np.integer)) and math.isfinite(eps) and eps > 0):
        raise ConfigError(f"eps must be finite and > 0, got {eps!r}", field="eps")
    p = np.asarray(P, dtype=float)
    inv = 1.0 / float(eps)
    return np.array(
        [[p[0, 0] * inv * inv, p[0, 1] * inv], [p[1, 0] * inv, p[1, 1]]],
        dtype=float,
    )
