"""Controller core: RES-CLF QP torque control of an SEA (closed form (36)), CLF matrices, rate estimation,
and the baseline PD and PD + disturbance-observer torque loops.

Pure: no I/O, no clock, never imports ``can``.
"""

from bench.control.baseline import (
    CONTROLLER_KINDS,
    BaselineResult,
    PdDobTorque,
    PdTorque,
    dob_cutoff_hz,
    pd_gains,
)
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
    "CONTROLLER_KINDS",
    "BaselineResult",
    "PdDobTorque",
    "PdTorque",
    "dob_cutoff_hz",
    "pd_gains",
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
