"""SEA plant models as plain ``f(t, x, u, p) -> dx`` functions (python-control style).

Two plant models from Ames & Holley (see ``docs/architecture.md``):

* :func:`locked_output`: the joint output is locked, eq. (30),
  ``J th'' + b th' + k th = tau_m`` with ``x = [theta, theta_dot]`` (motor angle, the spring deflection).
* :func:`weighted_link`: the free-output rig of Fig. 1 / Fig. 5 (10 lb weight on a 1 ft link), eqs.
  (37)-(38) for one joint with ``x = [q, q_dot, q_m, q_m_dot]``::

      M q''  + H(q, q') = k (q_m - q) + b (q_m' - q') + tau_ext
      J q_m'' + b (q_m' - q') + k (q_m - q) = tau_m
      M = m l^2 + link_inertia,  H = m g l sin(q) + joint_damping q' + coulomb tanh(q' / v_s)

  ``q = 0`` is the link hanging straight down; positive gravity torque pulls back towards ``q = 0``.

Plus :func:`rigid_link`, the rigid model (39) ``M q'' + H = u`` used for Theorem 1 comparisons.

Every model works on Python floats (fast scalar path: ``math`` functions, tuples out) and on numpy
arrays (batch: ``x`` of shape ``(n_states, n_runs)``, parameter fields may be arrays of shape
``(n_runs,)``; the result is an ``ndarray`` of the same shape as ``x``). ``u`` is ``(tau_m, tau_ext)``
for the plant models. All quantities are SI (rad, rad/s, N m, kg, m, s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence, Union

import numpy as np

from plant_emulator.errors import ModelError

__all__ = [
    "COULOMB_VELOCITY_SCALE_RAD_S",
    "LockedParams",
    "WeightedLinkParams",
    "PlantParams",
    "Model",
    "locked_output",
    "weighted_link",
    "rigid_link",
    "spring_torque",
    "joint_state",
    "motor_angle",
    "n_states",
    "model_for",
    "equilibrium_state",
    "LINK_FIELDS",
    "rig_params",
]

#: Velocity scale v_s (rad/s) of the smooth Coulomb friction ``coulomb * tanh(q_dot / v_s)``.
COULOMB_VELOCITY_SCALE_RAD_S: float = 0.01

Real = Union[float, np.ndarray]
State = Union[Sequence[float], np.ndarray]
Model = Callable[[float, Any, Any, Any], Any]


def _check(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> Any:
    """Validate a real (or array of reals) parameter; return a float or a float ndarray."""
    if isinstance(value, bool):
        raise ModelError(f"{name}: must be a real number, got a bool")
    if isinstance(value, (int, float, np.integer, np.floating)):
        v: Any = float(value)
        arr = np.asarray(v)
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"{name}: must be a real number or an array of reals, got {value!r}") from None
        if arr.ndim != 1 or arr.size == 0:
            raise ModelError(f"{name}: an array parameter must have shape (n_runs,), got {arr.shape}")
        v = arr
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name}: must be finite, got {value!r}")
    if positive and not np.all(arr > 0.0):
        raise ModelError(f"{name}: must be > 0, got {value!r}")
    if nonneg and not np.all(arr >= 0.0):
        raise ModelError(f"{name}: must be >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class LockedParams:
    """Locked-output SEA, eq. (30). Defaults are the documented bench defaults.

    Attributes:
        J_kgm2: motor (reflected) inertia, > 0.
        b_nms: motor-side damping, >= 0 (0 is allowed as the ideal undamped model).
        k_nm_per_rad: series spring stiffness, > 0.

    Fields may be floats or arrays of shape ``(n_runs,)`` for batches.
    """

    J_kgm2: float = 0.025
    b_nms: float = 1.0
    k_nm_per_rad: float = 300.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "J_kgm2", _check("J_kgm2", self.J_kgm2, positive=True))
        object.__setattr__(self, "b_nms", _check("b_nms", self.b_nms, nonneg=True))
        object.__setattr__(self, "k_nm_per_rad", _check("k_nm_per_rad", self.k_nm_per_rad, positive=True))


@dataclass(frozen=True)
class WeightedLinkParams:
    """Free-output SEA with a point mass on a link (Fig. 1 right, Fig. 5), eqs. (37)-(38).

    Attributes:
        J_kgm2: motor inertia, > 0.
        b_nms: spring-parallel damping b in (37)-(38), >= 0.
        k_nm_per_rad: series spring stiffness, > 0.
        link_mass_kg: point mass at the link tip (default 10 lb), >= 0.
        link_length_m: distance joint -> mass (default 1 ft), >= 0.
        link_inertia_kgm2: extra inertia about the joint (output rotor, link), >= 0;
            ``M = m l^2 + link_inertia_kgm2`` must be > 0.
        joint_damping_nms: viscous joint friction, >= 0.
        joint_coulomb_nm: Coulomb joint friction, >= 0, smoothed as
            ``joint_coulomb_nm * tanh(q_dot / COULOMB_VELOCITY_SCALE_RAD_S)`` (v_s = 0.01 rad/s).
        gravity_mps2: gravitational acceleration, >= 0.

    Fields may be floats or arrays of shape ``(n_runs,)`` for batches.
    """

    J_kgm2: float = LockedParams.J_kgm2
    b_nms: float = LockedParams.b_nms
    k_nm_per_rad: float = LockedParams.k_nm_per_rad
    link_mass_kg: float = 4.536
    link_length_m: float = 0.3048
    link_inertia_kgm2: float = 0.0
    joint_damping_nms: float = 0.05
    joint_coulomb_nm: float = 0.0
    gravity_mps2: float = 9.80665

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "J_kgm2", _check("J_kgm2", self.J_kgm2, positive=True))
        set_(self, "b_nms", _check("b_nms", self.b_nms, nonneg=True))
        set_(self, "k_nm_per_rad", _check("k_nm_per_rad", self.k_nm_per_rad, positive=True))
        set_(self, "link_mass_kg", _check("link_mass_kg", self.link_mass_kg, nonneg=True))
        set_(self, "link_length_m", _check("link_length_m", self.link_length_m, nonneg=True))
        set_(self, "link_inertia_kgm2", _check("link_inertia_kgm2", self.link_inertia_kgm2, nonneg=True))
        set_(self, "joint_damping_nms", _check("joint_damping_nms", self.joint_damping_nms, nonneg=True))
        set_(self, "joint_coulomb_nm", _check("joint_coulomb_nm", self.joint_coulomb_nm, nonneg=True))
        set_(self, "gravity_mps2", _check("gravity_mps2", self.gravity_mps2, nonneg=True))
        if not np.all(np.asarray(self.link_inertia_total_kgm2) > 0.0):
            raise ModelError(
                "link_inertia_kgm2: total link inertia link_mass_kg*link_length_m**2 + link_inertia_kgm2 must be > 0"
            )

    @property
    def link_inertia_total_kgm2(self) -> Real:
        """M = m l^2 + link_inertia about the joint."""
        return self.link_mass_kg * self.link_length_m * self.link_length_m + self.link_inertia_kgm2

    @property
    def gravity_torque_max_nm(self) -> Real:
        """m g l: the largest gravity torque (link horizontal)."""
        return self.link_mass_kg * self.gravity_mps2 * self.link_length_m


PlantParams = Union[LockedParams, WeightedLinkParams]


def _is_array(v: Any) -> bool:
    return isinstance(v, np.ndarray)


def _sin(v: Real) -> Real:
    return np.sin(v) if _is_array(v) else math.sin(v)


def _tanh(v: Real) -> Real:
    return np.tanh(v) if _is_array(v) else math.tanh(v)


def _pack(x: State, parts: tuple) -> Any:
    """Return ``parts`` as a tuple (scalar path) or as an ndarray shaped like ``x`` (batch path)."""
    if _is_array(x):
        out = np.empty(np.broadcast_shapes(x.shape, (len(parts),) + np.shape(parts[0])), dtype=float)
        for i, part in enumerate(parts):
            out[i] = part
        return out
    return parts


def _joint_load(q: Real, q_dot: Real, p: WeightedLinkParams) -> Real:
    """H(q, q_dot) = m g l sin(q) + joint_damping q_dot + coulomb tanh(q_dot / v_s)."""
    h = p.link_mass_kg * p.gravity_mps2 * p.link_length_m * _sin(q) + p.joint_damping_nms * q_dot
    # Skip the tanh on the fast path when there is no Coulomb friction.
    if _is_array(p.joint_coulomb_nm) or p.joint_coulomb_nm != 0.0:
        h = h + p.joint_coulomb_nm * _tanh(q_dot / COULOMB_VELOCITY_SCALE_RAD_S)
    return h


def locked_output(t: float, x: State, u: Sequence[Real], p: LockedParams) -> Any:
    """Locked-output SEA, eq. (30): ``J th'' + b th' + k th = tau_m``.

    Args:
        t: time in s (unused; the model is time invariant).
        x: ``[theta, theta_dot]``, motor angle (rad) and rate (rad/s); the joint is locked at 0.
        u: ``(tau_m, tau_ext)`` in N m; ``tau_ext`` is ignored (the locked joint takes it).
        p: :class:`LockedParams`.

    Returns:
        ``(theta_dot, theta_ddot)`` as a tuple for scalar x, an ndarray shaped like x for batches.
    """
    th = x[0]
    th_dot = x[1]
    th_ddot = (u[0] - p.b_nms * th_dot - p.k_nm_per_rad * th) / p.J_kgm2
    return _pack(x, (th_dot, th_ddot))


locked_output.joint_indices = None  # type: ignore[attr-defined]  # no joint state: locked at q = 0


def weighted_link(t: float, x: State, u: Sequence[Real], p: WeightedLinkParams) -> Any:
    """Full-order single-joint SEA with a weighted link, eqs. (37)-(38) plus an external joint torque.

    Args:
        t: time in s (unused).
        x: ``[q, q_dot, q_m, q_m_dot]``: joint angle (0 = hanging down), joint rate, motor angle,
            motor rate (rad, rad/s).
        u: ``(tau_m, tau_ext)``: motor torque and external torque acting on the joint (N m).
        p: :class:`WeightedLinkParams`.

    Returns:
        ``(q_dot, q_ddot, q_m_dot, q_m_ddot)`` (tuple for scalars, ndarray shaped like x for batches).
    """
    q = x[0]
    q_dot = x[1]
    q_m = x[2]
    q_m_dot = x[3]
    coupling = p.k_nm_per_rad * (q_m - q) + p.b_nms * (q_m_dot - q_dot)
    q_ddot = (coupling + u[1] - _joint_load(q, q_dot, p)) / p.link_inertia_total_kgm2
    q_m_ddot = (u[0] - coupling) / p.J_kgm2
    return _pack(x, (q_dot, q_ddot, q_m_dot, q_m_ddot))


weighted_link.joint_indices = (0, 1)  # type: ignore[attr-defined]


def rigid_link(t: float, x: State, u: Sequence[Real], p: WeightedLinkParams) -> Any:
    """Rigid model (39) of the weighted link: ``M q'' + H(q, q') = tau_joint + tau_ext``.

    Args:
        t: time in s (unused).
        x: ``[q, q_dot]`` (rad, rad/s).
        u: ``(tau_joint, tau_ext)``: the joint torque (the ideal actuator output, u_d in (39)) and the
            external torque, N m. Only the first element is required.
        p: :class:`WeightedLinkParams` (J, b, k unused).

    Returns:
        ``(q_dot, q_ddot)`` (tuple for scalars, ndarray shaped like x for batches).
    """
    q = x[0]
    q_dot = x[1]
    tau = u[0] + u[1] if len(u) > 1 else u[0]
    q_ddot = (tau - _joint_load(q, q_dot, p)) / p.link_inertia_total_kgm2
    return _pack(x, (q_dot, q_ddot))


rigid_link.joint_indices = (0, 1)  # type: ignore[attr-defined]


def spring_torque(x: State, p: PlantParams) -> Real:
    """Spring torque tau_s = k * theta_delta (N m): ``k*theta`` (locked) or ``k*(q_m - q)``."""
    if isinstance(p, LockedParams):
        return p.k_nm_per_rad * x[0]
    if isinstance(p, WeightedLinkParams):
        return p.k_nm_per_rad * (x[2] - x[0])
    raise ModelError(f"p: unsupported parameter type {type(p).__name__}")


def joint_state(x: State) -> tuple[Real, Real]:
    """Joint angle and rate ``(q, q_dot)``; ``(0, 0)`` for the locked model (2 states)."""
    if len(x) == 2:
        if _is_array(x):
            zero = np.zeros(np.shape(x[0]))
            return zero, zero.copy()
        return 0.0, 0.0
    if len(x) == 4:
        return x[0], x[1]
    raise ModelError(f"x: expected 2 (locked) or 4 (weighted link) states, got {len(x)}")


def motor_angle(x: State) -> Real:
    """Motor angle (rad): ``theta`` (locked) or ``q_m`` (weighted link)."""
    if len(x) == 2:
        return x[0]
    if len(x) == 4:
        return x[2]
    raise ModelError(f"x: expected 2 (locked) or 4 (weighted link) states, got {len(x)}")


def n_states(p: PlantParams) -> int:
    """Number of states of the plant model for ``p``: 2 (locked) or 4 (weighted link)."""
    if isinstance(p, LockedParams):
        return 2
    if isinstance(p, WeightedLinkParams):
        return 4
    raise ModelError(f"p: unsupported parameter type {type(p).__name__}")


def model_for(p: PlantParams) -> Model:
    """The plant model function for a parameter set: :func:`locked_output` or :func:`weighted_link`."""
    if isinstance(p, LockedParams):
        return locked_output
    if isinstance(p, WeightedLinkParams):
        return weighted_link
    raise ModelError(f"p: unsupported parameter type {type(p).__name__}")


def scalar_model_for(p: PlantParams) -> Model:
    """The plant model for one run's scalar parameters, with the parameters folded in once: the same
    ``f(t, x, u, p)`` as :func:`model_for`'s (the ``p`` it is called with is ignored), the same floating-
    point operations in the same order (bit-identical results), without the scalar/batch dispatch and
    the parameter look-ups of every call. The emulator evaluates its model 16 times a tick (RK4, 4
    substeps): this halves the weighted link's tick."""
    f = model_for(p)
    k, b, J = float(p.k_nm_per_rad), float(p.b_nms), float(p.J_kgm2)
    if f is locked_output:
        def locked(t: float, x: State, u: Sequence[Real], _p: Any = None) -> Any:
            th = x[0]
            th_dot = x[1]
            return th_dot, (u[0] - b * th_dot - k * th) / J

        locked.joint_indices = None  # type: ignore[attr-defined]
        return locked
    assert isinstance(p, WeightedLinkParams)
    mgl = float(p.link_mass_kg * p.gravity_mps2 * p.link_length_m)  # as _joint_load groups it
    damping, coulomb = float(p.joint_damping_nms), float(p.joint_coulomb_nm)
    inertia = float(p.link_inertia_total_kgm2)
    sin, tanh, v_s = math.sin, math.tanh, COULOMB_VELOCITY_SCALE_RAD_S

    def link(t: float, x: State, u: Sequence[Real], _p: Any = None) -> Any:
        q = x[0]
        q_dot = x[1]
        coupling = k * (x[2] - q) + b * (x[3] - q_dot)
        h = mgl * sin(q) + damping * q_dot
        if coulomb != 0.0:
            h = h + coulomb * tanh(q_dot / v_s)
        return q_dot, (coupling + u[1] - h) / inertia, x[3], (u[0] - coupling) / J

    link.joint_indices = weighted_link.joint_indices  # type: ignore[attr-defined]
    return link


#: the weighted link's own parameters (beyond J, b, k): also the rig fields of a profile
LINK_FIELDS: tuple[str, ...] = ("link_mass_kg", "link_length_m", "link_inertia_kgm2", "joint_damping_nms",
                                "joint_coulomb_nm", "gravity_mps2")


def rig_params(rigs: Any) -> PlantParams:
    """The model parameters of a rig, or of several rigs of one kind at once (a batch).

    Args:
        rigs: an object with the profile's ``rig`` fields (``kind`` "locked" or "weighted_link",
            ``J_kgm2``, ``b_nms``, ``k_nm_per_rad`` and, for the weighted link, :data:`LINK_FIELDS`), or a
            sequence of them of the same kind: a field that differs between them becomes a ``(n,)``
            array, one that is equal stays a float (the scalar fast paths).

    Raises:
        ModelError: an unknown kind, mixed kinds or an invalid value.
    """
    many = isinstance(rigs, (list, tuple))
    seq = list(rigs) if many else [rigs]
    kinds = {r.kind for r in seq}
    if len(kinds) != 1 or not kinds <= {"locked", "weighted_link"}:
        raise ModelError(f"rig kind: expected one of locked, weighted_link for every rig, got {sorted(kinds)}")
    names = ("J_kgm2", "b_nms", "k_nm_per_rad") + (LINK_FIELDS if seq[0].kind == "weighted_link" else ())

    def col(name: str) -> Any:
        if not many:
            return getattr(seq[0], name)
        v = np.array([float(getattr(r, name)) for r in seq])
        return float(v[0]) if np.all(v == v[0]) else v

    kw = {n: col(n) for n in names}
    return WeightedLinkParams(**kw) if seq[0].kind == "weighted_link" else LockedParams(**kw)


def equilibrium_state(p: PlantParams, tau_s_nm: Real) -> Any:
    """Resting state with spring torque ``tau_s_nm``.

    * locked: ``[tau_s/k, 0]``.
    * weighted link: the gravity-balanced joint angle ``q = asin(tau_s / (m g l))`` on the lower
      branch (|q| <= pi/2, frictionless balance), ``q_m = q + tau_s/k``, zero rates.

    Works on floats (tuple out) and on arrays (``tau_s_nm`` and/or p fields of shape (n_runs,);
    ndarray of shape (n_states, n_runs) out).

    Raises:
        ModelError: ``tau_s_nm`` not finite, or larger than m g l in magnitude for the weighted link.
    """
    tau = _check("tau_s_nm", tau_s_nm)
    if isinstance(p, LockedParams):
        th = tau / p.k_nm_per_rad
        parts: tuple = (th, 0.0 * th)
    elif isinstance(p, WeightedLinkParams):
        mgl = p.gravity_torque_max_nm
        tau_arr = np.asarray(tau)
        mgl_arr = np.asarray(mgl)
        if np.any(np.abs(tau_arr) > mgl_arr):
            raise ModelError(f"tau_s_nm: |tau_s| must be <= m*g*l = {mgl!r} N m for a resting link, got {tau!r}")
        if _is_array(tau) or _is_array(mgl):
            ratio = np.divide(tau_arr, mgl_arr, out=np.zeros(np.broadcast_shapes(tau_arr.shape, mgl_arr.shape)),
                              where=mgl_arr > 0.0)
            q = np.arcsin(np.clip(ratio, -1.0, 1.0))
        else:
            q = math.asin(max(-1.0, min(1.0, tau / mgl))) if mgl > 0.0 else 0.0
        q_m = q + tau / p.k_nm_per_rad
        parts = (q, 0.0 * q, q_m, 0.0 * q_m)
    else:
        raise ModelError(f"p: unsupported parameter type {type(p).__name__}")
    if any(_is_array(v) for v in parts):
        return np.array(np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in parts]))
    return tuple(float(v) for v in parts)
