"""Controller core: RES-CLF QP torque control of an SEA (closed form (36)), CLF matrices, rate estimation.

Pure: no I/O, no clock, never imports ``can``.
"""

from bench.control.care import clf_matrices, p_eps
from bench.control.estimator import RateEstimator, theta_delta_from_counts
from bench.control.resclf import TAU_QP_LIMIT, ClfBatchResult, ClfResult, ResClfQp, ResClfQpBatch

__all__ = [
    "TAU_QP_LIMIT",
    "ClfBatchResult",
    "ClfResult",
    "RateEstimator",
    "ResClfQp",
    "ResClfQpBatch",
    "clf_matrices",
    "p_eps",
    "theta_delta_from_counts",
]
