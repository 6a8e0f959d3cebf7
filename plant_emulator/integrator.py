"""Fixed-step classic RK4 for the plant models, with a zero-order hold on the motor torque.

One call of :func:`rk4_step` advances one control tick ``[t, t + dt_s)``:

* the motor torque ``u_m`` is held constant over the whole tick (zero-order hold, like a motor driver
  that applies the last command until the next one);
* the external joint torque ``disturbance(t, q, q_dot)`` (``None`` = 0) is evaluated at every RK stage
  from the stage time and stage state, so state-dependent disturbances (a grabbing hand) and
  time-varying ones (pushes) keep the 4th-order accuracy;
* the tick is split in ``substeps`` equal RK4 substeps.

Scalar runs pass ``x`` as a list/tuple of floats and get a tuple back (pure Python, no numpy
overhead). Batches pass an ndarray of shape ``(n_states, n_runs)`` and get an ndarray back; ``u_m``
may then be a float or an array of shape ``(n_runs,)`` and the disturbance receives ``q`` and
``q_dot`` arrays of shape ``(n_runs,)``.

Where the model's joint state lives is read from the model function's ``joint_indices`` attribute
(``(0, 1)`` for ``weighted_link`` and ``rigid_link``; ``None`` for ``locked_output``, whose joint is
locked: the disturbance is then not evaluated and 0 is passed). Models without the attribute are
assumed to have ``q, q_dot = x[0], x[1]``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np

from plant_emulator.errors import ModelError

__all__ = ["Disturbance", "rk4_step", "step", "simulate"]

#: ``disturbance(t_s, q_rad, q_dot_rad_s) -> tau_ext_nm`` (floats or arrays of shape (n_runs,)).
Disturbance = Callable[[float, Any, Any], Any]


def _joint_indices(f: Callable[..., Any]) -> Optional[tuple[int, int]]:
    return getattr(f, "joint_indices", (0, 1))


def _check_step_args(dt_s: float, substeps: int) -> None:
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0.0):
        raise ModelError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ModelError(f"substeps: must be an integer >= 1, got {substeps!r}")


def rk4_step(
    f: Callable[..., Any],
    t: float,
    x: Union[Sequence[float], np.ndarray],
    u_m: Any,
    p: Any,
    dt_s: float,
    substeps: int = 1,
    disturbance: Optional[Disturbance] = None,
) -> Any:
    """Advance ``x`` by one tick of ``dt_s`` seconds with classic RK4.

    Args:
        f: model ``f(t, x, (u_m, tau_ext), p) -> dx``.
        t: time at the start of the tick (s).
        x: state: list/tuple of floats (scalar run) or ndarray ``(n_states, n_runs)`` (batch).
        u_m: motor torque (N m), held constant over the tick (float, or array ``(n_runs,)``).
        p: model parameters.
        dt_s: tick length (s), > 0.
        substeps: number of equal RK4 substeps per tick, >= 1.
        disturbance: external joint torque ``disturbance(t, q, q_dot)`` evaluated at every RK stage,
            or ``None`` for no external torque.

    Returns:
        The state at ``t + dt_s``: a tuple of floats (scalar) or an ndarray (batch).

    Raises:
        ModelError: ``dt_s`` not finite and positive, or ``substeps`` not an integer >= 1.
    """
    _check_step_args(dt_s, substeps)
    idx = _joint_indices(f) if disturbance is not None else None
    h = dt_s / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    if isinstance(x, np.ndarray):
        return _rk4_batch(f, t, np.asarray(x, dtype=float), u_m, p, h, hh, h6, substeps, disturbance, idx)
    xs = tuple(x)
    r = range(len(xs))
    if idx is None:
        u = (u_m, 0.0)
        for i in range(substeps):
            ts = t + i * h
            k1 = f(ts, xs, u, p)
            x2 = [xs[j] + hh * k1[j] for j in r]
            k2 = f(ts + hh, x2, u, p)
            x3 = [xs[j] + hh * k2[j] for j in r]
            k3 = f(ts + hh, x3, u, p)
            x4 = [xs[j] + h * k3[j] for j in r]
            k4 = f(ts + h, x4, u, p)
            xs = tuple(xs[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in r)
        return xs
    iq, iqd = idx
    d = disturbance
    for i in range(substeps):
        ts = t + i * h
        tm = ts + hh
        te = ts + h
        k1 = f(ts, xs, (u_m, d(ts, xs[iq], xs[iqd])), p)  # type: ignore[misc]
        x2 = [xs[j] + hh * k1[j] for j in r]
        k2 = f(tm, x2, (u_m, d(tm, x2[iq], x2[iqd])), p)  # type: ignore[misc]
        x3 = [xs[j] + hh * k2[j] for j in r]
        k3 = f(tm, x3, (u_m, d(tm, x3[iq], x3[iqd])), p)  # type: ignore[misc]
        x4 = [xs[j] + h * k3[j] for j in r]
        k4 = f(te, x4, (u_m, d(te, x4[iq], x4[iqd])), p)  # type: ignore[misc]
        xs = tuple(xs[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in r)
    return xs


def _rk4_batch(
    f: Callable[..., Any],
    t: float,
    x: np.ndarray,
    u_m: Any,
    p: Any,
    h: float,
    hh: float,
    h6: float,
    substeps: int,
    disturbance: Optional[Disturbance],
    idx: Optional[tuple[int, int]],
) -> np.ndarray:
    def tau_ext(ts: float, xs: np.ndarray) -> Any:
        if idx is None:
            return 0.0
        return disturbance(ts, xs[idx[0]], xs[idx[1]])  # type: ignore[misc]

    for i in range(substeps):
        ts = t + i * h
        tm = ts + hh
        te = ts + h
        k1 = np.asarray(f(ts, x, (u_m, tau_ext(ts, x)), p))
        x2 = x + hh * k1
        k2 = np.asarray(f(tm, x2, (u_m, tau_ext(tm, x2)), p))
        x3 = x + hh * k2
        k3 = np.asarray(f(tm, x3, (u_m, tau_ext(tm, x3)), p))
        x4 = x + h * k3
        k4 = np.asarray(f(te, x4, (u_m, tau_ext(te, x4)), p))
        x = x + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


#: Alias with the name used in ``docs/architecture.md``.
step = rk4_step


def simulate(
    f: Callable[..., Any],
    x0: Union[Sequence[float], np.ndarray],
    u_of_tick: Any,
    p: Any,
    dt_s: float,
    n_ticks: int,
    substeps: int = 1,
    disturbance: Optional[Disturbance] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate ``n_ticks`` ticks from ``x0`` at ``t = 0`` (open loop), for tests and offline studies.

    Args:
        f, p, dt_s, substeps, disturbance: as for :func:`rk4_step`.
        x0: initial state (list/tuple of floats, or ndarray ``(n_states, n_runs)`` for a batch).
        u_of_tick: motor torque per tick: a callable ``u_of_tick(n) -> u_m`` for tick ``n``, a sequence
            or ndarray indexed by tick (first axis, length >= n_ticks), or a constant number.
        n_ticks: number of ticks, >= 0.

    Returns:
        ``(t_s, x)``: ``t_s`` of shape ``(n_ticks + 1,)`` and the states at those times, shape
        ``(n_ticks + 1, n_states)`` (scalar run) or ``(n_ticks + 1, n_states, n_runs)`` (batch).
    """
    if isinstance(n_ticks, bool) or not isinstance(n_ticks, (int, np.integer)) or n_ticks < 0:
        raise ModelError(f"n_ticks: must be an integer >= 0, got {n_ticks!r}")
    _check_step_args(dt_s, substeps)
    if callable(u_of_tick):
        u_at = u_of_tick
    elif isinstance(u_of_tick, (int, float)):
        const = float(u_of_tick)

        def u_at(n: int) -> float:
            return const
    else:
        seq = u_of_tick
        if len(seq) < n_ticks:
            raise ModelError(f"u_of_tick: needs at least n_ticks = {n_ticks} entries, got {len(seq)}")

        def u_at(n: int) -> Any:
            return seq[n]

    batch = isinstance(x0, np.ndarray)
    x: Any = np.array(x0, dtype=float) if batch else tuple(float(v) for v in x0)
    out = [np.array(x, dtype=float)]
    for n in range(n_ticks):
        x = rk4_step(f, n * dt_s, x, u_at(n), p, dt_s, substeps, disturbance)
        out.append(np.array(x, dtype=float))
    return np.arange(n_ticks + 1) * dt_s, np.stack(out)
