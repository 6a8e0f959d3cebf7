r"""Baseline SEA torque controllers: PD on the torque error, and PD with a disturbance observer (DOB).

Both control the spring torque ``tau_s = k theta_delta`` of the SEA ``J th'' + b th' + k th = tau_m``
(locked output; with a moving joint ``th = q_m - q`` and the joint's motion enters as a disturbance),
using the same measured deflection, rate estimate and setpoint in effect as the RES-CLF QP
(:mod:`bench.control.resclf`), and the same saturation ``|tau_m| <= tau_max``.

PD (the classic SEA torque loop)
--------------------------------
With ``e = k th - tau_d`` and ``e_dot = k th' - tau_d_dot``::

    tau_m = u_ff - kp e - kd e_dot,     u_ff = tau_d + (b/k) tau_d_dot + (J/k) tau_d_ddot

``u_ff`` is the nominal model's inverse applied to tau_d (with the driver's feedforward off the
derivatives are zero: ``u_ff = tau_d``, the static feedforward that holds tau_d at rest, so there is
no steady-state error). On the nominal locked model the closed loop is

    tau_s'' + ((b + kd k)/J) tau_s' + (k (1 + kp)/J) tau_s = (k (1 + kp)/J) tau_d + ...

i.e. natural frequency ``omega_n = sqrt(k (1 + kp) / J)`` and damping ``zeta = (b + kd k) / (2 J omega_n)``;
:func:`pd_gains` inverts this. The default gains (:data:`PD_OMEGA_N_RAD_S`, :data:`PD_ZETA`) give the
PD loop the closed-loop -3 dB bandwidth of the RES-CLF at 1/eps = 900 on the nominal locked rig, as
measured on the bench by ``python -m bench.sim.tuning`` (documented there; tests/test_baselines.py
re-measures it).

PD + disturbance observer
-------------------------
The DOB of Ohnishi et al. (K. Ohnishi, M. Shibata, T. Murakami, "Motion control for advanced
mechatronics", IEEE/ASME Trans. Mechatronics 1(1):56-67, 1996), in the form used for SEA torque
control by K. Kong, J. Bae and M. Tomizuka ("Control of rotary series elastic actuator for ideal
force-mode actuation in human-robot interaction applications", IEEE/ASME Trans. Mechatronics
14(1):105-118, 2009): with the spring-torque channel ``tau_s = P_n(s) (u + d)``,
``P_n(s) = k / (J s^2 + b s + k)`` the nominal model and ``d`` every input-equivalent disturbance
(model error, friction, the joint's motion), the observer estimates

    d_hat = Q(s) P_n(s)^-1 tau_s - Q(s) u,          u = u_pd - d_hat

with the Q-filter ``Q(s) = 1 / (tau_q s + 1)^2`` (unit DC gain, relative degree 2, so ``Q P_n^-1`` is
proper; ``tau_q = 1 / (2 pi f_q)``). ``Q P_n^-1 tau_s`` is evaluated without differentiating: with the
cascade ``y1' = (tau_s - y1)/tau_q``, ``y2' = (y1 - y2)/tau_q`` (``y2 = Q tau_s``), exactly
``y2' = (y1 - y2)/tau_q`` and ``y2'' = (tau_s - 2 y1 + y2)/tau_q^2``, so

    Q P_n^-1 tau_s = (J y2'' + b y2' + k y2) / k.

Both cascades (on tau_s and on the command ``u`` the driver sent last tick) are discretised step
invariantly per stage, ``y <- y + alpha (x - y)``, ``alpha = 1 - exp(-dt / tau_q)``. The default cutoff
``f_q`` is :data:`DOB_CUTOFF_PER_OMEGA_N` times the loop's natural frequency (in Hz).

Every class works on floats (one driver) and, with numpy arrays for the parameters and the inputs, on
a batch of runs: the same operations in the same order, so the two agree to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.errors import ConfigError

__all__ = ["CONTROLLER_KINDS", "DOB_CUTOFF_PER_OMEGA_N", "PD_OMEGA_N_RAD_S", "PD_ZETA", "BaselineResult",
           "PdDobTorque", "PdTorque", "dob_cutoff_hz", "pd_gains"]

#: ``controller.kind`` values, by their CONTROLLER_KIND wire value (the list index)
CONTROLLER_KINDS: tuple[str, ...] = ("res_clf_qp", "pd", "pd_dob")

#: Default PD closed loop: critically damped, with the natural frequency whose measured -3 dB bandwidth
#: on the nominal locked rig equals the RES-CLF's at 1/eps = 900 (``python -m bench.sim.tuning``).
PD_ZETA = 1.0
PD_OMEGA_N_RAD_S = 340.0
#: Default Q-filter cutoff of the DOB, per natural frequency of the PD loop (f_q = ratio * omega_n / 2 pi).
DOB_CUTOFF_PER_OMEGA_N = 1.0


def pd_gains(J: float, b: float, k: float, omega_n: float = PD_OMEGA_N_RAD_S,
             zeta: float = PD_ZETA) -> tuple[float, float]:
    """(kp, kd) placing the nominal locked closed loop at ``omega_n`` (rad/s) with damping ``zeta``:
    ``kp = omega_n^2 J / k - 1``, ``kd = (2 zeta omega_n J - b) / k``, each at least 0 (a plant that is
    already faster, or better damped, than asked gets no gain there)."""
    kp = omega_n * omega_n * J / k - 1.0
    kd = (2.0 * zeta * omega_n * J - b) / k
    return max(0.0, kp), max(0.0, kd)


def dob_cutoff_hz(omega_n: float = PD_OMEGA_N_RAD_S) -> float:
    """The default Q-filter cutoff (Hz) for a PD loop at ``omega_n`` (rad/s)."""
    return DOB_CUTOFF_PER_OMEGA_N * omega_n / (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class BaselineResult:
    """What the driver needs of one evaluation (floats, or arrays for a batch).

    ``V`` is the squared torque error ``e^2`` (N m^2), reported in the telemetry's V field; ``active`` is
    true (the loop always acts), ``saturated`` when the bound clipped the command.
    """

    tau_m: Any
    active: Any
    saturated: Any
    V: Any
    e: Any
    e_dot: Any


def _positive(name: str, v: Any, allow_zero: bool = False) -> Any:
    a = np.asarray(v, dtype=float)
    ok = np.isfinite(a) & ((a >= 0.0) if allow_zero else (a > 0.0))
    if not np.all(ok):
        raise ConfigError(f"{name} must be finite and {'>= 0' if allow_zero else '> 0'}, got {v!r}", field=name)
    return v


class PdTorque:
    """PD on the spring-torque error with model-inverse feedforward of tau_d, saturated at tau_max.

    Args:
        J, b, k: the controller's model (kg m^2, N m s/rad, N m/rad), > 0.
        kp: proportional gain (N m per N m of error), >= 0; kd: derivative gain (s), >= 0.
        tau_max: motor torque bound (N m), > 0 (inf allowed).
    Parameters may be floats or ``(n,)`` arrays (a batch).
    """

    def __init__(self, J: Any, b: Any, k: Any, kp: Any, kd: Any, tau_max: Any = math.inf) -> None:
        self.J, self.b, self.k = _positive("J", J), _positive("b", b), _positive("k", k)
        self.kp, self.kd = _positive("kp", kp, True), _positive("kd", kd, True)
        if not np.all(np.asarray(tau_max, dtype=float) > 0.0):
            raise ConfigError(f"tau_max must be > 0, got {tau_max!r}", field="tau_max")
        self.tau_max = tau_max
        self._bk = b / k
        self._jk = J / k
        self._batch = any(isinstance(v, np.ndarray) for v in (J, b, k, kp, kd, tau_max))

    def _pd(self, theta: Any, theta_dot: Any, tau_d: Any, tau_d_dot: Any, tau_d_ddot: Any) -> tuple[Any, Any, Any]:
        e = self.k * theta - tau_d
        ed = self.k * theta_dot - tau_d_dot
        u = (tau_d + self._bk * tau_d_dot + self._jk * tau_d_ddot) - self.kp * e - self.kd * ed
        return u, e, ed

    def _saturate(self, u: Any, e: Any, ed: Any) -> BaselineResult:
        tm = self.tau_max
        if self._batch or isinstance(u, np.ndarray):
            sat = (u > tm) | (u < -tm)
            return BaselineResult(np.minimum(np.maximum(u, -tm), tm), np.ones(np.shape(sat), bool), sat,
                                  e * e, e, ed)
        if u > tm:
            return BaselineResult(tm, True, True, e * e, e, ed)
        if u < -tm:
            return BaselineResult(-tm, True, True, e * e, e, ed)
        return BaselineResult(u, True, False, e * e, e, ed)

    def solve(self, theta: Any, theta_dot: Any, tau_d: Any, tau_d_dot: Any = 0.0,
              tau_d_ddot: Any = 0.0) -> BaselineResult:
        """The saturated command for this tick (same arguments as ``ResClfQp.solve``)."""
        return self._saturate(*self._pd(theta, theta_dot, tau_d, tau_d_dot, tau_d_ddot))

    def applied(self, tau_m: Any) -> None:
        """The command the driver sent this tick (the PD keeps no state)."""


class PdDobTorque(PdTorque):
    """:class:`PdTorque` plus the disturbance observer of the module doc (stateful: one per driver).

    Args:
        cutoff_hz: the Q-filter cutoff f_q (Hz), > 0; dt_s: the control period (s).
        The others as :class:`PdTorque`.
    """

    def __init__(self, J: Any, b: Any, k: Any, kp: Any, kd: Any, tau_max: Any, cutoff_hz: Any,
                 dt_s: float) -> None:
        super().__init__(J, b, k, kp, kd, tau_max)
        _positive("cutoff_hz", cutoff_hz)
        wq = 2.0 * math.pi * np.asarray(cutoff_hz, dtype=float) if isinstance(cutoff_hz, np.ndarray) \
            else 2.0 * math.pi * cutoff_hz
        self._wq = wq
        self._alpha = -np.expm1(-wq * dt_s) if isinstance(wq, np.ndarray) else -math.expm1(-wq * dt_s)
        # Q P_n^-1 x = c2 (x - 2 y1 + y2) + c1 (y1 - y2) + y2, with c2 = J wq^2 / k, c1 = b wq / k
        self._c2 = self._jk * wq * wq
        self._c1 = self._bk * wq
        self._ys = [0.0, 0.0]  # cascade on tau_s
        self._yu = [0.0, 0.0]  # cascade on the command sent
        self._u_prev: Any = 0.0
        self.d_hat: Any = 0.0

    def solve(self, theta: Any, theta_dot: Any, tau_d: Any, tau_d_dot: Any = 0.0,
              tau_d_ddot: Any = 0.0) -> BaselineResult:
        """The saturated command ``u_pd - d_hat`` for this tick; call :meth:`applied` with what was sent."""
        a = self._alpha
        x = self.k * theta
        ys, yu = self._ys, self._yu
        ys[0] = ys[0] + a * (x - ys[0])
        ys[1] = ys[1] + a * (ys[0] - ys[1])
        yu[0] = yu[0] + a * (self._u_prev - yu[0])
        yu[1] = yu[1] + a * (yu[0] - yu[1])
        inv = self._c2 * (x - 2.0 * ys[0] + ys[1]) + self._c1 * (ys[0] - ys[1]) + ys[1]
        self.d_hat = inv - yu[1]
        u, e, ed = self._pd(theta, theta_dot, tau_d, tau_d_dot, tau_d_ddot)
        return self._saturate(u - self.d_hat, e, ed)

    def applied(self, tau_m: Any) -> None:
        """The command the driver sent this tick (the observer's input for the next one)."""
        self._u_prev = tau_m
