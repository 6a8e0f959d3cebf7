"""The driver's per-tick torque computation, for one driver (floats) or a batch of drivers (arrays).

:class:`TorqueLaw` is what happens between an encoder frame and the motor command it answers: the
rate estimate of the spring deflection, the setpoint in effect (held, or extrapolated with
feedforward), the controller, and the clamp to the largest MotorCommand value within ``tau_max``;
plus the DriverTelemetry values. :class:`bench.driver.core.DriverCore` runs it on floats for one
driver, the vectorised batch (:mod:`bench.sim.batch`) on ``(n_runs,)`` arrays for many drivers at once,
each built from the :class:`DriverConfig` that driver holds; so the two are one computation (the
state machine, watchdogs and frames stay in the core: a batch run is a healthy, enabled driver).

Pure: no I/O, no clock, never imports ``can``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.control import CONTROLLER_KINDS, PdDobTorque, PdTorque, RateEstimator, ResClfQp, ResClfQpBatch
from bench.control import setpoint_in_effect
from bench.errors import ConfigError

__all__ = ["IDENTITY_Q", "FLOAT32_MAX", "TorqueLaw"]

IDENTITY_Q = (1.0, 0.0, 1.0)
FLOAT32_MAX = 3.4028234663852886e38
#: fields every driver of one batch must share (one estimator period, one Q, one telemetry cadence)
_SHARED = ("control_rate_hz", "Q", "counts_per_rev", "telemetry_decimation")


def _q_matrix(q: tuple[float, float, float]) -> list[list[float]] | None:
    return None if tuple(q) == IDENTITY_Q else [[q[0], q[1]], [q[1], q[2]]]


class _Clf:
    """The RES-CLF QP (scalar or batch) behind the controller interface (stateless)."""

    def __init__(self, qp: Any) -> None:
        self.qp = qp
        self.solve = qp.solve

    def applied(self, tau_m: Any) -> None:
        pass


def _controller(c: Any, J: Any, b: Any, k: Any, eps_inv: Any, tau_max: Any, kp: Any, kd: Any, fq: Any) -> Any:
    """The controller of kind ``c.controller_kind`` (scalar parameters, or arrays for a group of runs)."""
    kind = CONTROLLER_KINDS[c.controller_kind]
    if kind == "pd":
        return PdTorque(J, b, k, kp, kd, tau_max)
    if kind == "pd_dob":
        return PdDobTorque(J, b, k, kp, kd, tau_max, fq, 1.0 / c.control_rate_hz)
    q = _q_matrix(c.Q)
    if isinstance(J, np.ndarray):
        return _Clf(ResClfQpBatch(J, b, k, 1.0 / eps_inv, tau_max, Q=q))
    return _Clf(ResClfQp(J=J, b=b, k=k, eps=1.0 / eps_inv, tau_max=tau_max, Q=q))


class _Grouped:
    """A batch of drivers of several kinds: each kind's controller on its own runs, results merged."""

    def __init__(self, groups: list[tuple[np.ndarray, Any]], n: int) -> None:
        self.groups = groups
        self.n = n

    def solve(self, theta: Any, rate: Any, tau_d: Any, dot: Any, ddot: Any) -> Any:
        out = {f: np.zeros(self.n, dtype=bool if f in ("active", "saturated") else float)
               for f in ("tau_m", "active", "saturated", "V")}
        for idx, ctrl in self.groups:
            pick = [v[idx] if isinstance(v, np.ndarray) and v.ndim else v for v in (theta, rate, tau_d, dot, ddot)]
            r = ctrl.solve(*pick)
            for f, arr in out.items():
                arr[idx] = getattr(r, f)
        return _Merged(**out)

    def applied(self, tau_m: Any) -> None:
        for idx, ctrl in self.groups:
            ctrl.applied(tau_m[idx])


@dataclass(frozen=True, slots=True)
class _Merged:
    tau_m: np.ndarray
    active: np.ndarray
    saturated: np.ndarray
    V: np.ndarray


def _batch_controller(cfgs: list[Any], col: Any) -> Any:
    """One controller over every run when they share a kind, else one per kind (:class:`_Grouped`)."""
    kinds = np.array([c.controller_kind for c in cfgs])
    groups = []
    for kind in np.unique(kinds):
        idx = np.nonzero(kinds == kind)[0]
        sub = [cfgs[i] for i in idx]
        groups.append((idx, _controller(sub[0], *(col(sub, f) for f in (
            "J_kgm2", "b_nms", "k_nm_per_rad", "eps_inv", "tau_max", "pd_kp", "pd_kd", "dob_cutoff_hz")))))
    return groups[0][1] if len(groups) == 1 else _Grouped(groups, len(cfgs))


class TorqueLaw:
    """The torque a driver commands for one tick, from its configuration.

    Args:
        config: a :class:`bench.driver.core.DriverConfig` (one driver: floats in, floats out) or a
            sequence of them (a batch: ``(n,)`` arrays in and out, element i computed exactly as a single
            driver with ``config[i]`` would); in a batch the fields in ``_SHARED`` must be equal.
        tau_resolution: the MotorCommand TauM resolution (N m), from the DBC.
        tau_s_range: the DriverTelemetry TauS range (N m), from the DBC.

    Raises:
        ConfigError: an invalid controller parameter (e.g. Q not positive definite), or a batch whose
            drivers differ in a shared field.
    """

    def __init__(self, config: Any, tau_resolution: float, tau_s_range: tuple[float, float]) -> None:
        many = isinstance(config, Sequence)
        cfgs = list(config) if many else [config]
        if not cfgs:
            raise ConfigError("a batch needs at least one driver configuration", field="config")
        c0 = cfgs[0]
        for f in _SHARED:
            if any(getattr(c, f) != getattr(c0, f) for c in cfgs):
                raise ConfigError(f"every driver of a batch must share {f}", field=f)
        self.batch = many
        self.rate_hz = c0.control_rate_hz
        self.feedforward: Any = self._flags([c.feedforward for c in cfgs]) if many else bool(c0.feedforward)
        self.k_nm_per_rad: Any = self._col(cfgs, "k_nm_per_rad")
        tau_max = self._col(cfgs, "tau_max")
        if many:
            self.ctrl: Any = _batch_controller(cfgs, self._col)
            self.tau_limit: Any = np.floor(tau_max / tau_resolution + 1e-9) * tau_resolution
        else:
            self.ctrl = _controller(c0, c0.J_kgm2, c0.b_nms, c0.k_nm_per_rad, c0.eps_inv, c0.tau_max, c0.pd_kp,
                                    c0.pd_kd, c0.dob_cutoff_hz)
            # the largest command the MotorCommand frame can carry without exceeding tau_max once rounded
            self.tau_limit = math.floor(c0.tau_max / tau_resolution + 1e-9) * tau_resolution
        self.estimator = RateEstimator(1.0 / c0.control_rate_hz, self._col(cfgs, "rate_cutoff_hz"))
        self.tau_s_range = tau_s_range
        self._solve = self.ctrl.solve
        #: the command the driver sent this tick (zero when it held the torque): stateful controllers
        #: (the disturbance observer) take it as the next tick's input
        self.applied = self.ctrl.applied

    def _col(self, cfgs: list[Any], name: str) -> Any:
        if not self.batch:
            return getattr(cfgs[0], name)
        return np.array([float(getattr(c, name)) for c in cfgs])

    @staticmethod
    def _flags(v: list[bool]) -> Any:
        a = np.array(v, dtype=bool)
        return True if a.all() else False if not a.any() else a

    def step(self, theta: Any, steps: int, tau_d: Any, tau_d_dot: Any, tau_d_ddot: Any,
             age_ticks: Any) -> tuple[Any, Any]:
        """One tick: the spring deflection ``theta`` (rad) of this encoder frame (``steps`` ticks after
        the previous one), the setpoint held and the ticks since it arrived (capped by the caller).

        Returns:
            ``(result, tau_m)``: the controller's result (``ClfResult`` or ``ClfBatchResult``) and the
            motor torque, clamped to the largest MotorCommand value within ``tau_max``.
        """
        rate = self.estimator.update(theta, steps)  # steps > 1: ticks the plant skipped or frames lost
        if self.feedforward is False:  # the setpoint held, no derivatives (the common case, kept cheap)
            res = self._solve(theta, rate, tau_d, 0.0, 0.0)
        else:
            res = self._solve(theta, rate, *setpoint_in_effect(tau_d, tau_d_dot, tau_d_ddot, age_ticks,
                                                                self.rate_hz, self.feedforward))
        lim = self.tau_limit
        if self.batch:
            return res, np.minimum(np.maximum(res.tau_m, -lim), lim)
        tau_m = res.tau_m
        return res, (lim if tau_m > lim else -lim if tau_m < -lim else tau_m)

    def telemetry(self, theta: Any, v: Any) -> tuple[Any, Any]:
        """DriverTelemetry values: the spring torque the model sees (clipped to the frame's range) and the
        CLF value (at most the largest float32)."""
        lo, hi = self.tau_s_range
        ts = self.k_nm_per_rad * theta
        if self.batch:
            return np.minimum(np.maximum(ts, lo), hi), np.where(v < FLOAT32_MAX, v, FLOAT32_MAX)
        return max(lo, min(hi, ts)), (v if v < FLOAT32_MAX else FLOAT32_MAX)
