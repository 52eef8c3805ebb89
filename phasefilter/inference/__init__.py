"""What is estimated from samples: task, phase, speed and weights.

- :mod:`~phasefilter.inference.protocol`: the estimator protocol and its registry
  (``make_estimator(name, models)``, :func:`estimator_names`: the only list of estimators);
- :mod:`~phasefilter.inference.grid.bank`, :mod:`~phasefilter.inference.kalman.bank`: the registered
  recursive estimators (the alpha grid of the paper; the joint phase-and-weights EKF), over
  the batch alpha grid of :mod:`~phasefilter.inference.grid.posterior`;
- :mod:`~phasefilter.inference.task_posterior`: the one interface of every result a user reads;
- :mod:`~phasefilter.inference.online` (:class:`OnlineFilter`, :class:`Belief`),
  :mod:`~phasefilter.inference.run` (batch recognition, :func:`filter_session`),
  :mod:`~phasefilter.inference.filter_result` (:class:`FilterResult`);
- :mod:`~phasefilter.inference.smoother`: GTSAM factor-graph smoothing of recorded sessions
  (gtsam imported only when a graph is built).
"""

from phasefilter.inference import grid, kalman, mixture  # noqa: F401  (registers them)
from phasefilter.inference.belief import Belief
from phasefilter.inference.filter_result import FilterResult
from phasefilter.inference.grid.bank import GridBank, GridFilterState
from phasefilter.inference.kalman.bank import KalmanBank, KalmanBankState
from phasefilter.inference.mixture.bank import MixtureBank, MixtureState
from phasefilter.inference.online import FilterHistory, OnlineFilter
from phasefilter.inference.protocol import (
    DEFAULT_METHOD,
    Estimator,
    EstimatorState,
    estimator_names,
    make_estimator,
    register,
)
from phasefilter.inference.run import Recognition, filter_session
from phasefilter.inference.task_posterior import Estimate, TaskPosterior

__all__ = [
    "DEFAULT_METHOD",
    "Belief",
    "Estimate",
    "Estimator",
    "EstimatorState",
    "FilterHistory",
    "FilterResult",
    "GridBank",
    "GridFilterState",
    "KalmanBank",
    "KalmanBankState",
    "MixtureBank",
    "MixtureState",
    "OnlineFilter",
    "Recognition",
    "TaskPosterior",
    "estimator_names",
    "filter_session",
    "make_estimator",
    "register",
]
