r"""RES-CLF QP torque controller for a series elastic actuator (paper Sec. IV and VI, eqs. (8), (30)-(36)).

Derivation
----------
Locked-output SEA (30): ``J th'' + b th' + k th = tau_m`` with ``th = theta_delta`` the spring
deflection (motor minus joint angle) and ``tau = k th`` the spring torque. The output error and its
derivative are

    e     = k th  - tau_d
    e_dot = k th' - tau_d_dot

so ``z = (e, e_dot)`` obeys the double integrator (34) ``z' = F z + G mu`` with

    mu = e_ddot = (k/J) (tau_m - b th' - k th) - tau_d_ddot.

With ``P_eps = I_eps P I_eps = [[p11, p12], [p12, p22]]`` (18), (45) the RES-CLF and its Lie
derivatives (19) are, written out as scalars (``a = p11 e + p12 e_dot``, ``c = p12 e + p22 e_dot``,
i.e. ``(a, c) = P_eps z``):

    V      = z^T P_eps z                      = e a + e_dot c
    L_F V  = z^T (F^T P_eps + P_eps F) z      = 2 a e_dot
    L_G V  = 2 z^T P_eps G                    = 2 c                     (= psi1_z)
    psi0_z = L_F V + (gamma/eps) V                                      (8)

The CLF condition ``psi0_z + psi1_z mu <= 0`` in motor-torque form (35) is
``psi0 + psi1 tau_m <= 0`` with

    psi0 = psi0_z - psi1_z (k/J) (b th' + k th) - psi1_z tau_d_ddot
    psi1 = psi1_z k/J

and the min-norm QP ``min tau_m^2  s.t.  psi0 + psi1 tau_m <= 0`` has the closed form (36)

    tau_qp = -psi0/psi1  if psi0 > 0,   else exactly 0.0.

With ``tau_d_dot = tau_d_ddot = 0`` this is exactly the paper's controller (tau_d held constant in (46)).

Saturation
----------
With the bound ``|tau_m| <= tau_max`` the QP is ``min tau^2 s.t. psi0 + psi1 tau <= 0, |tau| <= tau_max``.
If ``|tau_qp| <= tau_max`` then ``tau_qp`` is its exact solution. Otherwise the QP is infeasible (the
CLF half-line ``psi1 tau <= -psi0`` does not meet the box) and the bound wins: ``tau_m = clip(tau_qp,
-tau_max, tau_max)``, the feasible point of least constraint violation (the violation
``psi0 + psi1 tau`` is linear in ``tau``, so it is smallest at the box end nearest ``tau_qp``).
``saturated`` is then True: ``tau_m`` does not satisfy the CLF constraint.

Degenerate case (psi1 -> 0)
---------------------------
``psi1`` vanishes on the line ``p12 e + p22 e_dot = 0``, where the RES-CARE (22) gives
``psi0 = psi0_z <= 0`` so the controller outputs 0. By rounding, or with a large ``b th' + k th`` or
``tau_d_ddot`` term, ``psi0 > 0`` can coexist with a tiny ``psi1``; then ``-psi0/psi1`` is huge or not
finite. The rule, with ``TAU_QP_LIMIT = 1e12`` N m (dimensionally a torque; far above any actuator
and far below float overflow):

* if ``psi0 > 0`` and ``psi0 >= TAU_QP_LIMIT * |psi1|`` (this includes ``psi1 == 0``; i.e. the
  unsaturated solution would have ``|tau_qp| >= 1e12`` N m), the case is *degenerate*:
  ``tau_qp = -copysign(TAU_QP_LIMIT, psi1)`` (0.0 when ``psi1`` is 0 or NaN), and
  ``tau_m = -sign(psi1) * tau_max`` if ``tau_max`` is finite (the least-violation box end; 0.0 when
  ``psi1`` is 0 or NaN, where every torque violates equally), else ``tau_m = 0.0``;
  ``saturated = True``.

So ``tau_m`` and ``tau_qp`` are never inf or NaN. Inputs are assumed finite (callers validate frames;
``solve`` does not check them, to stay fast). For inputs so large that ``V`` or ``psi0`` overflow
(``|k th|`` beyond ~1e100 for typical eps) the diagnostic fields may be inf/NaN, but ``tau_m`` stays
finite: NaN ``psi0`` fails ``psi0 > 0`` (output 0.0) and inf ``psi0`` is degenerate.

Cost: ``solve`` is scalar float arithmetic on constants precomputed in ``__init__`` (about 1-2 us in
CPython); ``command`` skips building the result. ``ResClfQpBatch`` does the same arithmetic, in the
same order, on numpy arrays (one element per run), so it agrees with ``ResClfQp`` to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.control.care import clf_matrices, p_eps
from bench.errors import ConfigError

__all__ = ["TAU_QP_LIMIT", "ClfResult", "ClfBatchResult", "ResClfQp", "ResClfQpBatch"]

TAU_QP_LIMIT = 1e12
"""Unsaturated torques of this magnitude (N m) or more are treated as degenerate (see module doc)."""


@dataclass(frozen=True, slots=True)
class ClfResult:
    """One controller evaluation.

    Attributes:
        tau_m: motor torque command (N m), after saturation.
        tau_qp: unsaturated QP solution (36) (N m).
        V: RES-CLF value ``z^T P_eps z``.
        psi0: constant term of the CLF constraint in motor-torque form (35).
        psi1: coefficient of ``tau_m`` in that constraint.
        active: True if the CLF constraint binds, i.e. ``psi0 > 0`` before control.
        saturated: True if ``tau_m`` differs from the QP solution (bound hit or degenerate case),
            i.e. the returned torque does not satisfy the CLF constraint.
        e: torque error ``k theta_delta - tau_d`` (N m).
        e_dot: its derivative ``k theta_delta_dot - tau_d_dot`` (N m/s).
    """

    tau_m: float
    tau_qp: float
    V: float
    psi0: float
    psi1: float
    active: bool
    saturated: bool
    e: float
    e_dot: float


# Fast construction of the frozen slotted result: bypass the frozen __init__ (which costs ~1 us
# through object.__setattr__) by writing the slots through their member descriptors.
_new = object.__new__
_s_tau_m = ClfResult.tau_m.__set__  # type: ignore[attr-defined]
_s_tau_qp = ClfResult.tau_qp.__set__  # type: ignore[attr-defined]
_s_v = ClfResult.V.__set__  # type: ignore[attr-defined]
_s_psi0 = ClfResult.psi0.__set__  # type: ignore[attr-defined]
_s_psi1 = ClfResult.psi1.__set__  # type: ignore[attr-defined]
_s_active = ClfResult.active.__set__  # type: ignore[attr-defined]
_s_sat = ClfResult.saturated.__set__  # type: ignore[attr-defined]
_s_e = ClfResult.e.__set__  # type: ignore[attr-defined]
_s_e_dot = ClfResult.e_dot.__set__  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class ClfBatchResult:
    """``ClfResult`` fields as numpy arrays, one element per run."""

    tau_m: np.ndarray
    tau_qp: np.ndarray
    V: np.ndarray
    psi0: np.ndarray
    psi1: np.ndarray
    active: np.ndarray
    saturated: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray


def _positive_finite(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}", field=name) from None
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}", field=name)
    return v


def _positive_bound(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}", field=name) from None
    if not v > 0.0:  # rejects NaN, 0 and negatives; +inf allowed
        raise ConfigError(f"{name} must be > 0 (inf allowed), got {value!r}", field=name)
    return v


class ResClfQp:
    """RES-CLF QP torque controller (36) with saturation, for one actuator.

    Args:
        J: motor-side inertia (kg m^2), finite > 0.
        b: spring damping (N m s/rad), finite > 0.
        k: spring stiffness (N m/rad), finite > 0.
        eps: RES-CLF time scale (s); convergence rate ``gamma/eps``; finite > 0.
        tau_max: motor torque bound (N m), > 0, ``math.inf`` for none.
        Q: CARE weight (2x2 SPD), None for the identity (closed form (45)).

    Raises:
        ConfigError: on an invalid parameter (``field`` names it).
    """

    __slots__ = (
        "J", "b", "k", "eps", "tau_max", "P", "P_eps", "gamma",
        "_p11", "_p12", "_p22", "_ge", "_kj", "_kjb", "_batch",
    )

    def __init__(
        self,
        J: float,
        b: float,
        k: float,
        eps: float,
        tau_max: float = math.inf,
        Q: object = None,
    ) -> None:
        self.J = _positive_finite("J", J)
        self.b = _positive_finite("b", b)
        self.k = _positive_finite("k", k)
        self.eps = _positive_finite("eps", eps)
        self.tau_max = _positive_bound("tau_max", tau_max)
        self.P, self.gamma = clf_matrices(Q)
        self.P_eps = p_eps(self.P, self.eps)
        self._p11 = float(self.P_eps[0, 0])
        self._p12 = float(self.P_eps[0, 1])
        self._p22 = float(self.P_eps[1, 1])
        self._ge = self.gamma / self.eps
        self._kj = self.k / self.J
        self._kjb = self._kj * self.b
        self._batch: ResClfQpBatch | None = None

    def __repr__(self) -> str:
        return (
            f"ResClfQp(J={self.J!r}, b={self.b!r}, k={self.k!r}, eps={self.eps!r}, "
            f"tau_max={self.tau_max!r}, gamma={self.gamma!r})"
        )

    def solve(
        self,
        theta_delta: float,
        theta_delta_dot: float,
        tau_d: float,
        tau_d_dot: float = 0.0,
        tau_d_ddot: float = 0.0,
    ) -> ClfResult:
        """Evaluate the controller: all CLF terms and the saturated motor torque.

        Args:
            theta_delta: spring deflection (rad), motor minus joint angle.
            theta_delta_dot: its rate (rad/s).
            tau_d: desired spring torque (N m).
            tau_d_dot, tau_d_ddot: its derivatives (feedforward; 0 gives the paper's controller).

        Returns:
            ClfResult. Inputs are assumed finite (not checked).
        """
        kth = self.k * theta_delta
        e = kth - tau_d
        ed = self.k * theta_delta_dot - tau_d_dot
        p12 = self._p12
        a = self._p11 * e + p12 * ed
        c = p12 * e + self._p22 * ed
        v = e * a + ed * c
        psi1z = c + c
        psi0 = (a + a) * ed + self._ge * v - psi1z * (
            self._kjb * theta_delta_dot + self._kj * kth + tau_d_ddot
        )
        psi1 = psi1z * self._kj
        r = _new(ClfResult)
        if psi0 > 0.0:
            _s_active(r, True)
            if psi0 < TAU_QP_LIMIT * abs(psi1):
                tau_qp = -psi0 / psi1
                tm = self.tau_max
                if tau_qp > tm:
                    _s_tau_m(r, tm)
                    _s_sat(r, True)
                elif tau_qp < -tm:
                    _s_tau_m(r, -tm)
                    _s_sat(r, True)
                else:
                    _s_tau_m(r, tau_qp)
                    _s_sat(r, False)
                _s_tau_qp(r, tau_qp)
            else:
                tau_qp, tau_m = self._degenerate(psi1)
                _s_tau_m(r, tau_m)
                _s_tau_qp(r, tau_qp)
                _s_sat(r, True)
        else:
            _s_active(r, False)
            _s_tau_m(r, 0.0)
            _s_tau_qp(r, 0.0)
            _s_sat(r, False)
        _s_v(r, v)
        _s_psi0(r, psi0)
        _s_psi1(r, psi1)
        _s_e(r, e)
        _s_e_dot(r, ed)
        return r

    def command(
        self,
        theta_delta: float,
        theta_delta_dot: float,
        tau_d: float,
        tau_d_dot: float = 0.0,
        tau_d_ddot: float = 0.0,
    ) -> float:
        """Return only the motor torque ``tau_m`` (fast path); equals ``solve(...).tau_m``."""
        kth = self.k * theta_delta
        e = kth - tau_d
        ed = self.k * theta_delta_dot - tau_d_dot
        p12 = self._p12
        a = self._p11 * e + p12 * ed
        c = p12 * e + self._p22 * ed
        psi1z = c + c
        psi0 = (a + a) * ed + self._ge * (e * a + ed * c) - psi1z * (
            self._kjb * theta_delta_dot + self._kj * kth + tau_d_ddot
        )
        if psi0 > 0.0:
            psi1 = psi1z * self._kj
            if psi0 < TAU_QP_LIMIT * abs(psi1):
                tau_qp = -psi0 / psi1
                tm = self.tau_max
                if tau_qp > tm:
                    return tm
                if tau_qp < -tm:
                    return -tm
                return tau_qp
            return self._degenerate(psi1)[1]
        return 0.0

    def _degenerate(self, psi1: float) -> tuple[float, float]:
        """(tau_qp, tau_m) in the degenerate case ``psi0 >= TAU_QP_LIMIT*|psi1|`` (module doc)."""
        tm = self.tau_max
        if psi1 > 0.0:
            return -TAU_QP_LIMIT, (-tm if tm != math.inf else 0.0)
        if psi1 < 0.0:
            return TAU_QP_LIMIT, (tm if tm != math.inf else 0.0)
        return 0.0, 0.0  # psi1 == 0 or NaN

    def solve_batch(
        self,
        theta_delta: np.ndarray,
        theta_delta_dot: np.ndarray,
        tau_d: np.ndarray,
        tau_d_dot: np.ndarray | float = 0.0,
        tau_d_ddot: np.ndarray | float = 0.0,
    ) -> ClfBatchResult:
        """``solve`` elementwise on numpy arrays, with this controller's (scalar) parameters."""
        if self._batch is None:
            self._batch = ResClfQpBatch(
                self.J, self.b, self.k, self.eps, self.tau_max, Q=self._q_for_batch()
            )
        return self._batch.solve(theta_delta, theta_delta_dot, tau_d, tau_d_dot, tau_d_ddot)

    def _q_for_batch(self) -> _PreSolved:
        return _PreSolved(self.P, self.gamma)


class _PreSolved:
    """Internal: an already solved (P, gamma) pair handed to ResClfQpBatch."""

    __slots__ = ("P", "gamma")

    def __init__(self, P: np.ndarray, gamma: float) -> None:
        self.P = P
        self.gamma = gamma


def _param_array(name: str, value: object, allow_inf: bool) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number or a 1-D array of numbers", field=name) from None
    if arr.ndim > 1:
        raise ConfigError(f"{name} must be a scalar or 1-D, got shape {arr.shape}", field=name)
    ok = arr > 0.0 if allow_inf else (np.isfinite(arr) & (arr > 0.0))
    if not np.all(ok):
        what = "> 0 (inf allowed)" if allow_inf else "finite and > 0"
        raise ConfigError(f"{name} must be {what}", field=name)
    return arr


class ResClfQpBatch:
    """The RES-CLF QP on numpy arrays: one element per run, parameters scalar or per run.

    Each of J, b, k, eps, tau_max is a float or a 1-D array (broadcast against the states);
    Q is shared by all runs. ``solve`` returns a ``ClfBatchResult`` that agrees elementwise with
    ``ResClfQp(J_i, b_i, k_i, eps_i, tau_max_i, Q).solve(...)`` (same operations in the same order).

    Raises:
        ConfigError: on an invalid parameter.
    """

    __slots__ = (
        "J", "b", "k", "eps", "tau_max", "P", "P_eps", "gamma",
        "_p11", "_p12", "_p22", "_ge", "_kj", "_kjb", "_tm_finite",
    )

    def __init__(
        self,
        J: float | np.ndarray,
        b: float | np.ndarray,
        k: float | np.ndarray,
        eps: float | np.ndarray,
        tau_max: float | np.ndarray = math.inf,
        Q: object = None,
    ) -> None:
        self.J = _param_array("J", J, False)
        self.b = _param_array("b", b, False)
        self.k = _param_array("k", k, False)
        self.eps = _param_array("eps", eps, False)
        self.tau_max = _param_array("tau_max", tau_max, True)
        try:
            np.broadcast_shapes(self.J.shape, self.b.shape, self.k.shape, self.eps.shape,
                                self.tau_max.shape)
        except ValueError:
            raise ConfigError("parameter arrays must have the same length", field="J") from None
        if isinstance(Q, _PreSolved):
            self.P, self.gamma = Q.P, Q.gamma
        else:
            self.P, self.gamma = clf_matrices(Q)
        inv = 1.0 / self.eps
        self._p11 = float(self.P[0, 0]) * inv * inv
        self._p12 = float(self.P[0, 1]) * inv
        self._p22 = float(self.P[1, 1])
        p12, p11 = np.broadcast_arrays(self._p12, self._p11)
        # P_eps per run: shape (n, 2, 2), or (2, 2) when eps is a scalar
        self.P_eps = np.stack(
            [np.stack([p11, p12], -1), np.stack([p12, np.full(p11.shape, self._p22)], -1)], -2
        )
        self._ge = self.gamma / self.eps
        self._kj = self.k / self.J
        self._kjb = self._kj * self.b
        self._tm_finite = np.isfinite(self.tau_max)

    def solve(
        self,
        theta_delta: np.ndarray,
        theta_delta_dot: np.ndarray,
        tau_d: np.ndarray,
        tau_d_dot: np.ndarray | float = 0.0,
        tau_d_ddot: np.ndarray | float = 0.0,
    ) -> ClfBatchResult:
        """Elementwise ``ResClfQp.solve`` on arrays (see the module doc for the rules)."""
        with np.errstate(over="ignore", invalid="ignore"):  # huge inputs: see module doc
            return self._solve(
                np.asarray(theta_delta, dtype=float), np.asarray(theta_delta_dot, dtype=float),
                tau_d, tau_d_dot, tau_d_ddot,
            )

    def _solve(self, th: np.ndarray, thd: np.ndarray, tau_d: object, tau_d_dot: object,
               tau_d_ddot: object) -> ClfBatchResult:
        kth = self.k * th
        e = kth - tau_d
        ed = self.k * thd - tau_d_dot
        a = self._p11 * e + self._p12 * ed
        c = self._p12 * e + self._p22 * ed
        v = e * a + ed * c
        psi1z = c + c
        psi0 = (a + a) * ed + self._ge * v - psi1z * (self._kjb * thd + self._kj * kth + tau_d_ddot)
        psi1 = psi1z * self._kj
        psi0, psi1, tm, finite = np.broadcast_arrays(psi0, psi1, self.tau_max, self._tm_finite)
        active = psi0 > 0.0
        ok = active & (psi0 < TAU_QP_LIMIT * np.abs(psi1))
        tau_qp = np.zeros(psi0.shape)
        np.divide(-psi0, psi1, out=tau_qp, where=ok)
        tau_m = np.where(ok, np.minimum(np.maximum(tau_qp, -tm), tm), 0.0)
        sat = ok & ((tau_qp > tm) | (tau_qp < -tm))
        deg = active & ~ok
        if np.any(deg):
            pos = deg & (psi1 > 0.0)
            neg = deg & (psi1 < 0.0)
            tau_qp = np.where(pos, -TAU_QP_LIMIT, np.where(neg, TAU_QP_LIMIT, tau_qp))
            bound = np.where(finite, tm, 0.0)
            tau_m = np.where(pos, -bound, np.where(neg, bound, tau_m))
            sat = sat | deg
        return ClfBatchResult(
            tau_m=tau_m, tau_qp=tau_qp, V=v, psi0=psi0, psi1=psi1,
            active=active, saturated=sat, e=e, e_dot=ed,
        )
