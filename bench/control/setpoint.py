"""The desired torque a driver tracks between setpoints (pure; floats or numpy arrays)."""

from __future__ import annotations

from typing import Any

__all__ = ["tau_d_in_effect", "setpoint_in_effect"]


def tau_d_in_effect(tau_d: Any, tau_d_dot: Any, tau_d_ddot: Any, age_ticks: Any, rate_hz: float) -> Any:
    """The tau_d a feedforward driver tracks ``age_ticks`` control periods after its setpoint arrived:
    the setpoint's Taylor expansion ``tau_d + tau_d_dot s + tau_d_ddot s^2 / 2``, s = age / rate."""
    s = age_ticks * (1.0 / rate_hz)
    return tau_d + s * (tau_d_dot + 0.5 * s * tau_d_ddot)


def setpoint_in_effect(tau_d: Any, tau_d_dot: Any, tau_d_ddot: Any, age_ticks: Any, rate_hz: float,
                       feedforward: Any) -> tuple[Any, Any, Any]:
    """(tau_d, tau_d_dot, tau_d_ddot) the controller is given ``age_ticks`` ticks after the setpoint.

    Without feedforward the setpoint's value held and zero derivatives; with it the Taylor expansion
    (:func:`tau_d_in_effect`) and its derivative. ``feedforward`` is a bool, or a bool array (a batch,
    one flag per run; the other arguments then broadcast against it).
    """
    if feedforward is False:
        return tau_d, 0.0, 0.0
    tau_e = tau_d_in_effect(tau_d, tau_d_dot, tau_d_ddot, age_ticks, rate_hz)
    dot_e = tau_d_dot + age_ticks * (1.0 / rate_hz) * tau_d_ddot
    if feedforward is True:
        return tau_e, dot_e, tau_d_ddot
    import numpy as np

    return np.where(feedforward, tau_e, tau_d), np.where(feedforward, dot_e, 0.0), np.where(feedforward, tau_d_ddot, 0.0)
