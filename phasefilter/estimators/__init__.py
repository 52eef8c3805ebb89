"""Recursive estimators of task, phase and weights behind one protocol.

``make_estimator(name, models, **options)`` builds a registered estimator; the
registered names are :func:`estimator_names` (``"grid"``, ``"kalman"``).
"""

from phasefilter.estimators import grid_bank, kalman_bank  # noqa: F401  (registers them)
from phasefilter.estimators.base import (
    Estimator,
    EstimatorState,
    FilterResult,
    estimator_names,
    make_estimator,
    register,
)
from phasefilter.estimators.grid_bank import GridBank, GridFilterState
from phasefilter.estimators.kalman_bank import KalmanBank, KalmanBankState

__all__ = [
    "Estimator",
    "EstimatorState",
    "FilterResult",
    "GridBank",
    "GridFilterState",
    "KalmanBank",
    "KalmanBankState",
    "estimator_names",
    "make_estimator",
    "register",
]
