"""Factor-graph smoothing of recorded sessions with GTSAM (SPEC section 7).

One graph per task, built from plain arrays (:mod:`~.problem`) and factors with analytic
Jacobians (:mod:`~.factors`), solved in batch by Levenberg-Marquardt (:mod:`~.solve`,
:func:`smooth`), by the iterated extended Kalman smoother on the same cost (:mod:`~.iterated`,
``smooth(..., "iterated")``, no gtsam needed) or online over a fixed lag (:mod:`~.fixed_lag`,
:class:`FixedLagSmoother`); the posterior of each task and of the session is
:mod:`~.smooth_result` (:class:`SmoothResult`). ``gtsam`` is imported only when a graph is built.
"""

from phasefilter.inference.smoother.factors import (
    constant_factor,
    custom_factor,
    graph_keys,
    motion_terms,
    motion_whitener,
    observation_terms,
    segment_factor,
)
from phasefilter.inference.smoother.fixed_lag import FixedLagSmoother
from phasefilter.inference.smoother.iterated import IteratedSmoother
from phasefilter.inference.smoother.problem import TaskProblem, make_problem
from phasefilter.inference.smoother.smooth_result import SmoothResult, TaskSmooth, load_result
from phasefilter.inference.smoother.solve import METHODS, TIMINGS, build_graph, smooth, smooth_task

__all__ = [
    "METHODS",
    "TIMINGS",
    "FixedLagSmoother",
    "IteratedSmoother",
    "SmoothResult",
    "TaskProblem",
    "TaskSmooth",
    "build_graph",
    "constant_factor",
    "custom_factor",
    "graph_keys",
    "load_result",
    "make_problem",
    "motion_terms",
    "motion_whitener",
    "observation_terms",
    "segment_factor",
    "smooth",
    "smooth_task",
]
