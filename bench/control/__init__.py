"""Controller core: RES-CLF QP torque control of an SEA (closed form (36)), CLF matrices, rate estimation.

Pure: no I/O, no clock, never imports ``can``.
"""

from bench.control.care import clf_matrices, p_eps
from bench.control.estimator import (
    RateEstimator,
    count_difference,
    deflection_of_difference,
    theta_delta_from_counts,
)
from bench.control.resclf import TAU_QP_LIMIT, ClfBatchResult, ClfResult, ResClfQp, ResClfQpBatch
from bench.control.setpoint import setpoint_in_effect, tau_d_in_effect

__all__ = [
    "TAU_QP_LIMIT",
    "ClfBatchResult",
    "ClfResult",
    "RateEstimator",
    "ResClfQp",
    "ResClfQpBatch",
    "clf_matrices",
    "count_difference",
    "deflection_of_difference",
    "setpoint_in_effect",
    "tau_d_in_effect",
    "p_eps",
    "theta_delta_from_counts",
]
