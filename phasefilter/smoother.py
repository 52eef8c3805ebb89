"""Factor-graph smoothing of recorded sessions with GTSAM (SPEC section 7).

One graph per task. Variables (``gtsam`` is imported only when a graph is built):

- ``eps`` (key ``w0``): the human weights, whitened, ``w_H = mu_H + L eps`` with
  ``L L^T = Sigma_HH`` from an eigendecomposition (directions of zero prior variance are
  dropped, so a rank-deficient covariance cannot give a silently wrong MAP) and a unit
  Gaussian prior on ``eps``. The robot weights are recovered exactly from ``w_H``.
- ``timing="variable"``: a phase state ``x_i = (z_i, log zdot_i)`` per sample (keys
  ``x0, x1, ..``), the Kalman filter's process model between consecutive samples
  (:func:`phasefilter.estimators.kalman_bank.transition`; the noise of
  :func:`~phasefilter.estimators.kalman_bank.process_noise` with ``dt`` floored at
  :data:`DT_FLOOR`, evaluated once at the initial estimate) and the filter's prior
  predicted to the first sample.
- ``timing="constant"``: the paper's model, one temporal scaling ``alpha`` (key ``a0``)
  with the model's ``N(alpha_mean, alpha_std^2)`` prior and ``z_i = alpha t_i / D_nom``; with
  ``alpha=`` given it is known and the graph is linear in ``eps``.

Observation factors ``y_id = psi(z_i)^T w_d + v`` (NaN components dropped) have analytic
Jacobians. Python callbacks dominate the cost, so the samples are grouped into segments
of :data:`DEFAULT_SEGMENT` and each segment is one factor (observations plus the motion
between its states). Every error is whitened in Python and every Jacobian's shape is
checked before gtsam sees it: a badly shaped Jacobian crashes gtsam's bindings
outright instead of raising.

The batch smoother is Levenberg-Marquardt with tight tolerances, started from the forward
Kalman filter (:func:`phasefilter.filter_session`); the posterior is the Laplace
approximation at the MAP, from ``gtsam.Marginals``. :class:`FixedLagSmoother` is the
online variant on ``gtsam.IncrementalFixedLagSmoother``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.polynomial.hermite_e import hermegauss
from numpy.typing import ArrayLike, NDArray

from phasefilter._validation import check_choice, check_float_array, check_int, check_scalar
from phasefilter.estimators.kalman_bank import KalmanBank, process_noise
from phasefilter.phase import PhaseMap, condition_on_nodes, gauss_hermite_points, log_normalize
from phasefilter.promp import InteractionProMP, TrajectoryDistribution, WeightPosterior
from phasefilter.session import Session
from phasefilter.tasks import TaskLibrary

FloatArray = NDArray[np.float64]

METHODS = ("batch", "fixed-lag")
TIMINGS = ("variable", "constant")
DEFAULT_SEGMENT = 20
DEFAULT_LAG = 1.0  # s
DT_FLOOR = 1e-3  # s: the motion noise of samples closer than this is that of DT_FLOOR
NOISE_RATE_SPREAD = 3.0
RANK_TOL = 1e-10  # relative eigenvalue below which a prior direction counts as zero
# Levenberg-Marquardt: stop when the cost (about 0.5 chi^2) changes by < 1e-9 relative or
# 1e-9 absolute; gtsam's defaults (1e-5) stop short of the MAP on the weight-phase coupling
RELATIVE_TOL = 1e-9
ABSOLUTE_TOL = 1e-9
MAX_ITERATIONS = 200
START_LOG_RATIO = 7.0  # nats: start at grid nodes with >= 1e-3 of the best's posterior
_ALPHA_NODES, _ALPHA_WEIGHTS = hermegauss(7)
_ALPHA_WEIGHTS = _ALPHA_WEIGHTS / _ALPHA_WEIGHTS.sum()
RESULT_KIND = "SmoothResult"
RESULT_VERSION = 1


def _gtsam() -> Any:
    try:
        import gtsam
    except ImportError as exc:  # pragma: no cover - gtsam is in [all]
        raise ImportError(
            "Smoothing needs gtsam: pip install 'phasefilter[smooth]' (or '[all]')"
        ) from exc
    return gtsam


# ====================================================================== problem
@dataclass(frozen=True, eq=False)
class TaskProblem:
    """Everything one task's graph needs, as plain arrays (no gtsam objects).

    Attributes
    ----------
    model : InteractionProMP
    t : array, shape (n_samples,)
        Seconds since onset.
    y : array, shape (n_samples, n_human), NaN = not seen
    factor : array, shape (n_human * n_basis, rank)
        ``L`` with ``L L^T = Sigma_HH``.
    prior_mean, prior_cov : arrays, shapes (2,) and (2, 2)
        Prior of the first phase state ``(z, log zdot)`` at ``t[0]`` (variable timing).
    rate_noise : float
        ``q`` of the log rate (1/s).
    """

    model: InteractionProMP
    t: FloatArray
    y: FloatArray
    factor: FloatArray
    prior_mean: FloatArray
    prior_cov: FloatArray
    rate_noise: float
    rows: tuple[FloatArray, FloatArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        sample, dof = np.nonzero(~np.isnan(self.y))
        object.__setattr__(self, "rows", (sample, dof))

    @property
    def rank(self) -> int:
        """Dimension of ``eps``."""
        return int(self.factor.shape[1])

    @property
    def n_observed(self) -> int:
        """Observed scalar components."""
        return int(self.rows[0].size)

    def weights_h(self, eps: FloatArray) -> FloatArray:
        """``w_H = mu_H + L eps``, shape (n_human * n_basis,)."""
        return self.model.mean[: self.factor.shape[0]] + self.factor @ eps

    def eps_of(self, w_h: FloatArray) -> FloatArray:
        """Least-squares ``eps`` with ``mu_H + L eps`` closest to ``w_h``."""
        return np.linalg.lstsq(self.factor, w_h - self.model.mean[: self.factor.shape[0]])[0]

    def log_normalizer(self) -> float:
        """Sum of ``-0.5 log det(2 pi C)`` of the observation noise of every observed row."""
        var = self.model.noise_var[self.rows[1]]
        return float(-0.5 * np.sum(np.log(2 * np.pi * var)))


def whitening_factor(cov: FloatArray) -> FloatArray:
    """``L`` (n, rank) with ``L L^T = cov`` from the eigenvalues above ``RANK_TOL`` * max."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    keep = vals > RANK_TOL * max(float(vals.max()), 0.0)
    return vecs[:, keep] * np.sqrt(vals[keep])


def make_problem(
    model: InteractionProMP,
    t: FloatArray,
    y: FloatArray,
    onset_std: float | None = None,
    rate_noise: float | None = None,
    rate_std: float | None = None,
) -> TaskProblem:
    """The graph data of one task; the phase prior and ``q`` are the Kalman filter's."""
    options = {
        key: value
        for key, value in (("onset_std", onset_std), ("rate_noise", rate_noise))
        if value is not None
    }
    bank = KalmanBank((model,), rate_std=rate_std, **options)
    state = bank.predict(bank.init(), float(t[0]) if t.size else 0.0)
    n_h = model.n_human_weights
    return TaskProblem(
        model,
        t,
        y,
        whitening_factor(model.cov[:n_h, :n_h]),
        state.mean[0, :2].copy(),
        state.cov[0, :2, :2].copy(),
        float(bank.rate_noise[0]),
    )


# ================================================================ factor maths
def observation_terms(
    problem: TaskProblem, rows: NDArray[np.intp], z: FloatArray, eps: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Whitened errors of observed components and their derivatives.

    Parameters
    ----------
    problem : TaskProblem
    rows : array of int, shape (m,)
        Indices into ``problem.rows`` (the observed (sample, dof) pairs).
    z : array, shape (m,)
        Phase of each row's sample.
    eps : array, shape (rank,)

    Returns
    -------
    error : array, shape (m,)
        ``(psi(z)^T w_d - y) / sigma_d``.
    d_z : array, shape (m,)
        Derivative of each error by its phase.
    d_eps : array, shape (m, rank)
    """
    model = problem.model
    sample, dof = problem.rows[0][rows], problem.rows[1][rows]
    sigma = np.sqrt(model.noise_var[dof])
    n_basis = model.n_basis
    w = problem.weights_h(eps).reshape(model.n_human, n_basis)[dof]  # (m, N)
    psi, dpsi = model.basis.value_and_derivative(z)
    error = (np.sum(psi * w, axis=1) - problem.y[sample, dof]) / sigma
    d_z = np.sum(dpsi * w, axis=1) / sigma
    blocks = problem.factor.reshape(model.n_human, n_basis, -1)[dof]  # (m, N, rank)
    d_eps = np.einsum("mn,mnk->mk", psi, blocks) / sigma[:, None]
    return error, d_z, d_eps


def motion_whitener(problem: TaskProblem, log_rate: FloatArray, dt: FloatArray) -> FloatArray:
    """``inv(chol(Q))`` of each step's process noise, array shape (n_steps, 2, 2).

    ``Q`` is the Kalman filter's at the given log rates with ``dt`` floored at ``DT_FLOOR``.
    """
    mean = np.zeros((log_rate.size, 2))
    mean[:, 1] = log_rate
    Q = np.stack(
        [
            process_noise(mean[i : i + 1], np.array([problem.rate_noise]), max(d, DT_FLOOR))[0]
            for i, d in enumerate(dt)
        ]
    ).reshape(-1, 2, 2)
    return np.linalg.inv(np.linalg.cholesky(Q))


def clipped_log_rate(problem: TaskProblem, log_rate: FloatArray) -> FloatArray:
    """Log rates clipped to the prior mean +- ``NOISE_RATE_SPREAD`` prior stds."""
    spread = NOISE_RATE_SPREAD * np.sqrt(problem.prior_cov[1, 1])
    centre = problem.prior_mean[1]
    return np.clip(log_rate, centre - spread, centre + spread)


def motion_log_normalizer(whitener: FloatArray) -> float:
    """Sum of ``-0.5 log det(2 pi Q)`` over steps with the given whiteners."""
    logdet_w = np.log(np.abs(whitener[:, 0, 0] * whitener[:, 1, 1]))
    return float(np.sum(logdet_w) - whitener.shape[0] * np.log(2 * np.pi))


def motion_terms(
    x_from: FloatArray, x_to: FloatArray, dt: FloatArray, whitener: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Whitened motion errors and Jacobians of consecutive phase states.

    Parameters
    ----------
    x_from, x_to : arrays, shape (n_steps, 2)
        ``(z, log zdot)`` before and after each step.
    dt : array, shape (n_steps,)
    whitener : array, shape (n_steps, 2, 2)

    Returns
    -------
    error : array, shape (n_steps, 2)
        ``W [z' - z - exp(r) dt, r' - r]``.
    d_from, d_to : arrays, shape (n_steps, 2, 2)
    """
    rate = np.exp(x_from[:, 1])
    raw = np.stack([x_to[:, 0] - x_from[:, 0] - rate * dt, x_to[:, 1] - x_from[:, 1]], axis=1)
    jac = np.zeros((dt.size, 2, 2))
    jac[:, 0, 0] = jac[:, 1, 1] = -1.0
    jac[:, 0, 1] = -rate * dt
    return np.einsum("sij,sj->si", whitener, raw), whitener @ jac, whitener.copy()


# ============================================================== gtsam factors
def checked_jacobians(
    blocks: Sequence[FloatArray], n_error: int, dims: Sequence[int]
) -> list[FloatArray]:
    """Validate Jacobian blocks before they go to gtsam (whose bindings crash on bad ones).

    Raises
    ------
    ValueError
        If the number of blocks, a block's shape or its values are wrong.
    """
    if len(blocks) != len(dims):
        raise ValueError(f"Expected {len(dims)} Jacobian blocks, got {len(blocks)}")
    out = []
    for i, (block, dim) in enumerate(zip(blocks, dims, strict=True)):
        block = np.asarray(block, dtype=np.float64)
        if block.shape != (n_error, dim):
            raise ValueError(
                f"Expected Jacobian block {i} with shape ({n_error}, {dim}), got {block.shape}"
            )
        if not np.isfinite(block).all():
            raise ValueError(f"Expected finite values in Jacobian block {i}")
        out.append(np.ascontiguousarray(block))
    return out


def custom_factor(
    keys: Sequence[int],
    dims: Sequence[int],
    n_error: int,
    evaluate: Callable[[list[FloatArray], bool], tuple[FloatArray, list[FloatArray] | None]],
) -> Any:
    """A ``gtsam.CustomFactor`` with unit noise around a whitened Python error.

    ``evaluate(values, want_jacobians)`` gets the keys' vectors in order and returns the
    error (n_error,) and, when asked, one Jacobian block (n_error, dims[i]) per key; both
    are validated here, so a mistake raises ``ValueError`` instead of crashing gtsam.
    """
    gtsam = _gtsam()
    keys = [int(k) for k in keys]

    def error_function(_: Any, values: Any, jacobians: Any) -> FloatArray:
        vectors = [values.atVector(k) for k in keys]
        error, blocks = evaluate(vectors, jacobians is not None)
        error = np.asarray(error, dtype=np.float64).reshape(-1)
        if error.shape != (n_error,) or not np.isfinite(error).all():
            raise ValueError(f"Expected a finite error of length {n_error}, got {error.shape}")
        if jacobians is not None:
            for i, block in enumerate(checked_jacobians(blocks or [], n_error, dims)):
                jacobians[i] = block
        return error

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n_error), keys, error_function)


def _keys() -> tuple[int, Callable[[int], int], int]:
    gtsam = _gtsam()
    return gtsam.symbol("w", 0), (lambda i: gtsam.symbol("x", i)), gtsam.symbol("a", 0)


def segment_factor(
    problem: TaskProblem,
    states: NDArray[np.intp],
    rows: NDArray[np.intp],
    whitener: FloatArray,
    key_index: NDArray[np.intp] | None = None,
) -> Any:
    """One factor over ``eps`` and consecutive phase states (variable timing).

    Parameters
    ----------
    states : array of int, shape (s,)
        Consecutive sample indices ``i0 .. i0 + s - 1``; motion between each pair.
    rows : array of int
        Observed rows (into ``problem.rows``) owned by this segment; their samples must be
        in ``states``.
    whitener : array, shape (s - 1, 2, 2)
        Motion whiteners of the segment's steps.
    key_index : array of int, shape (s,), optional
        Numbers of the states' gtsam keys (default ``states``; the fixed-lag smoother
        builds each factor from a two-sample problem of its own).
    """
    w_key, x_key, _ = _keys()
    states = np.asarray(states)
    local = problem.rows[0][rows] - states[0]
    dt = np.diff(problem.t[states])
    n_obs, n_steps, n_states = rows.size, states.size - 1, states.size
    n_error = n_obs + 2 * n_steps
    dims = [problem.rank] + [2] * n_states

    obs_index = np.arange(n_obs)
    step_rows = n_obs + 2 * np.arange(n_steps)[:, None] + np.arange(2)[None, :]  # (steps, 2)
    step_from = np.arange(n_steps)[:, None]

    def evaluate(values: list[FloatArray], jac: bool) -> tuple[FloatArray, list | None]:
        eps, x = values[0], np.stack(values[1:])
        e_obs, d_z, d_eps = observation_terms(problem, rows, x[local, 0], eps)
        e_mot, d_from, d_to = motion_terms(x[:-1], x[1:], dt, whitener)
        error = np.concatenate([e_obs, e_mot.reshape(-1)])
        if not jac:
            return error, None
        d_w = np.zeros((n_error, problem.rank))
        d_w[:n_obs] = d_eps
        d_x = np.zeros((n_states, n_error, 2))
        d_x[local, obs_index, 0] = d_z
        d_x[step_from, step_rows, :] = d_from
        d_x[step_from + 1, step_rows, :] = d_to
        return error, [d_w, *d_x]

    key_index = states if key_index is None else np.asarray(key_index)
    return custom_factor([w_key] + [x_key(int(i)) for i in key_index], dims, n_error, evaluate)


def constant_factor(
    problem: TaskProblem, rows: NDArray[np.intp], alpha: float | None = None
) -> Any:
    """One factor of observation rows under ``z = alpha t / D`` (alpha a variable or known)."""
    w_key, _, a_key = _keys()
    tau = problem.t[problem.rows[0][rows]] / problem.model.duration
    n_error = rows.size

    def evaluate(values: list[FloatArray], jac: bool) -> tuple[FloatArray, list | None]:
        a = float(values[1][0]) if alpha is None else alpha
        error, d_z, d_eps = observation_terms(problem, rows, a * tau, values[0])
        if not jac:
            return error, None
        blocks = [d_eps] + ([] if alpha is not None else [(d_z * tau)[:, None]])
        return error, blocks

    keys = [w_key] + ([a_key] if alpha is None else [])
    dims = [problem.rank] + ([1] if alpha is None else [])
    return custom_factor(keys, dims, n_error, evaluate)


def _row_segments(problem: TaskProblem, size: int) -> list[tuple[NDArray[np.intp], NDArray]]:
    """Split the samples into consecutive segments; (states, owned rows) of each."""
    n = problem.t.size
    starts = np.arange(0, n, size)
    out = []
    sample = problem.rows[0]
    for s in starts:
        stop = min(s + size, n)
        states = np.arange(s, min(stop + 1, n))  # share the next segment's first state
        rows = np.flatnonzero((sample >= s) & (sample < stop))
        if states.size > 1 or rows.size:
            out.append((states, rows))
    return out


# =============================================================== batch graph
@dataclass(frozen=True, eq=False)
class Graph:
    """A task's factor graph with its initial values and bookkeeping (gtsam objects)."""

    problem: TaskProblem
    timing: str
    graph: Any
    initial: Any
    log_normalizer: float
    alpha: float | None


def build_graph(
    problem: TaskProblem,
    timing: str = "variable",
    init_states: FloatArray | None = None,
    init_weights_h: FloatArray | None = None,
    alpha: float | None = None,
    segment: int = DEFAULT_SEGMENT,
    noise_log_rates: FloatArray | None = None,
) -> Graph:
    """The factor graph of one task.

    Parameters
    ----------
    problem : TaskProblem
    timing : {"variable", "constant"}
    init_states : array, shape (n_samples, 2), optional
        Initial ``(z, log zdot)`` per sample (variable timing); also where the motion noise
        is evaluated. Default: the prior mean run forward at its rate.
    init_weights_h : array, shape (n_human * n_basis,), optional
        Initial human weights; default the prior mean.
    alpha : float, optional
        Constant timing only: a known temporal scaling (no alpha variable).
    segment : int
        Samples per factor.
    noise_log_rates : array, shape (n_samples - 1,), optional
        Log rates at which each step's motion noise is evaluated (it is then fixed).
        Default the initial states' log rates, clipped to the prior mean
        +- ``NOISE_RATE_SPREAD`` prior stds (a forward filter that has lost a wrong task
        can report rates of e^-10, whose noise would make the system singular).
    """
    gtsam = _gtsam()
    w_key, x_key, a_key = _keys()
    model, n = problem.model, problem.t.size
    graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorVector(w_key, np.zeros(problem.rank), _unit(problem.rank)))
    eps0 = np.zeros(problem.rank) if init_weights_h is None else problem.eps_of(init_weights_h)
    initial.insert(w_key, eps0)
    log_norm = -0.5 * problem.rank * np.log(2 * np.pi) + problem.log_normalizer()
    if timing == "constant":
        if alpha is None:
            noise = gtsam.noiseModel.Isotropic.Sigma(1, model.alpha_std)
            graph.add(gtsam.PriorFactorVector(a_key, np.array([model.alpha_mean]), noise))
            initial.insert(a_key, np.array([model.alpha_mean]))
            log_norm += -0.5 * np.log(2 * np.pi * model.alpha_std**2)
        rows = np.arange(problem.n_observed)
        for chunk in np.array_split(rows, max(1, int(np.ceil(rows.size / (4 * segment))))):
            if chunk.size:
                graph.add(constant_factor(problem, chunk, alpha))
        return Graph(problem, timing, graph, initial, float(log_norm), alpha)
    if init_states is None:
        rate = np.exp(problem.prior_mean[1])
        init_states = np.stack(
            [
                problem.prior_mean[0] + rate * (problem.t - problem.t[0]),
                np.full(n, problem.prior_mean[1]),
            ],
            axis=1,
        )
    init_states = np.asarray(init_states, dtype=np.float64)
    graph.add(
        gtsam.PriorFactorVector(
            x_key(0), problem.prior_mean, gtsam.noiseModel.Gaussian.Covariance(problem.prior_cov)
        )
    )
    log_norm += -0.5 * np.linalg.slogdet(2 * np.pi * problem.prior_cov)[1]
    if noise_log_rates is None:
        noise_log_rates = clipped_log_rate(problem, init_states[:-1, 1])
    whitener = motion_whitener(problem, np.asarray(noise_log_rates), np.diff(problem.t))
    log_norm += motion_log_normalizer(whitener)
    for i in range(n):
        initial.insert(x_key(i), init_states[i].copy())
    for states, rows in _row_segments(problem, segment):
        graph.add(segment_factor(problem, states, rows, whitener[states[:-1]]))
    return Graph(problem, timing, graph, initial, float(log_norm), None)


def _unit(dim: int) -> Any:
    return _gtsam().noiseModel.Unit.Create(dim)


def optimize(g: Graph, max_iterations: int = MAX_ITERATIONS) -> tuple[Any, int]:
    """Levenberg-Marquardt with tight tolerances; returns (values, iterations)."""
    gtsam = _gtsam()
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(RELATIVE_TOL)
    params.setAbsoluteErrorTol(ABSOLUTE_TOL)
    params.setMaxIterations(max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(g.graph, g.initial, params)
    values = optimizer.optimize()
    return values, int(optimizer.iterations())


def laplace_log_evidence(g: Graph, values: Any) -> float:
    """``log p(y)`` by the Laplace approximation at ``values`` (exact for a linear graph).

    ``log p(y, x*) + d/2 log 2 pi - 1/2 log det(J^T J)``, with ``J`` the whitened Jacobian of
    every factor at ``x*`` (the Gauss-Newton Hessian) and ``d`` the number of unknowns.
    """
    linear = g.graph.linearize(values)
    dim = sum(values.atVector(k).size for k in values.keys())  # noqa: SIM118 (gtsam Values)
    # an explicit COLAMD ordering: the default one of ``eliminateMultifrontal()`` reported
    # well-conditioned systems here (eigenvalues 1 .. 1.6e7) as indeterminate
    ordering = _gtsam().Ordering.ColamdGaussianFactorGraph(linear)
    try:
        logdet_r = linear.eliminateMultifrontal(ordering).logDeterminant()  # = 1/2 log det H
    except RuntimeError:  # "indeterminate" on some stiff but well-posed chains: go dense
        sign, logdet = np.linalg.slogdet(linear.hessian()[0])
        if sign <= 0:
            raise ValueError("The smoothed posterior is not positive definite") from None
        logdet_r = 0.5 * logdet
    log_joint = g.log_normalizer - g.graph.error(values)
    return float(log_joint + 0.5 * dim * np.log(2 * np.pi) - logdet_r)


# ============================================================= task posterior
@dataclass(frozen=True, eq=False)
class TaskSmooth:
    """The smoothed posterior of one task (Laplace approximation at the MAP).

    Attributes
    ----------
    name : str
    model : InteractionProMP
    timing : {"variable", "constant"}
    t : array, shape (n_samples,)
        Anchor times: the session's samples (variable timing).
    state_mean : array, shape (n_anchors, n_timing)
        ``(z, log zdot)`` per sample (variable) or ``alpha`` once (constant; n_anchors 1).
    state_cov : array, shape (n_anchors, n_timing, n_timing)
    state_cross : array, shape (n_anchors, n_timing, n_human * n_basis)
        Covariance between each anchor's timing and the human weights.
    weights_mean, weights_cov : arrays, shapes (n_h,) and (n_h, n_h)
        Marginal posterior of the human weights ``w_H``.
    log_evidence : float
    n_observed : int
    iterations : int
        Optimiser iterations (0 for the fixed-lag smoother).
    """

    name: str
    model: InteractionProMP
    timing: str
    t: FloatArray
    state_mean: FloatArray
    state_cov: FloatArray
    state_cross: FloatArray
    weights_mean: FloatArray
    weights_cov: FloatArray
    log_evidence: float
    n_observed: int
    iterations: int = 0

    def __repr__(self) -> str:
        return (
            f"TaskSmooth({self.name!r}, timing={self.timing!r}, n_anchors="
            f"{self.state_mean.shape[0]}, log_evidence={self.log_evidence:.4g}, "
            f"iterations={self.iterations})"
        )

    def anchor(self, t: FloatArray) -> NDArray[np.intp]:
        """Index of the anchor each time is read from (the latest sample at or before it)."""
        if self.timing == "constant":
            return np.zeros(np.shape(t), np.intp)
        return np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 1)

    def phase_map(self, j: int) -> PhaseMap:
        """The timing belief read at anchor ``j``."""
        return self._components(j)[0]

    def _components(self, j: int) -> tuple[PhaseMap, FloatArray, FloatArray]:
        """Phase map, human-weight means at its components (C, n_h) and their covariance."""
        mean, cov, cross = self.state_mean[j], self.state_cov[j], self.state_cross[j]
        duration = self.model.duration
        if self.timing == "constant":
            std = float(np.sqrt(max(cov[0, 0], 0.0)))
            nodes = np.maximum(mean[0] + std * _ALPHA_NODES, 1e-9)[:, None]
            pm = PhaseMap(
                np.zeros(nodes.shape[0]), nodes[:, 0] / duration, _ALPHA_WEIGHTS, duration
            )
        else:
            pm = PhaseMap.from_gaussian(float(self.t[j]), mean, cov, duration)
            nodes = gauss_hermite_points(mean, cov)
        means_h, cov_h = condition_on_nodes(
            self.weights_mean, self.weights_cov, mean, cov, cross, nodes
        )
        return pm, means_h, cov_h

    def weight_posterior(self, j: int = -1) -> WeightPosterior:
        """Weights (human and robot) jointly with the timing at anchor ``j`` (a mixture)."""
        j = int(np.arange(self.state_mean.shape[0])[j])
        pm, means_h, cov_h = self._components(j)
        return self.model.mixture_from_human(pm, means_h, cov_h[None], None, self.n_observed)

    def phase(self, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and std of the phase (clipped to [0, 1]) at times ``t``, shapes (n_t,)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        mean, std = np.empty(t.shape), np.empty(t.shape)
        index = self.anchor(t)
        for j in np.unique(index):
            sel = index == j
            mean[sel], std[sel] = self.phase_map(int(j)).phase(t[sel])
        return mean, std

    def predict(self, t: ArrayLike, include_noise: bool = False) -> TrajectoryDistribution:
        """Smoothed distribution of every DoF at times ``t`` (s), each read at its anchor."""
        t = check_float_array(np.atleast_1d(np.asarray(t, dtype=np.float64)), "t", ndim=1)
        index = self.anchor(t)
        dim = self.model.n_dofs
        mean, var = np.empty((t.size, dim)), np.empty((t.size, dim))
        for j in np.unique(index):
            sel = index == j
            dist = self.model.predict(
                t[sel], self.weight_posterior(int(j)), include_noise=include_noise
            )
            mean[sel], var[sel] = dist.mean, dist.var
        return TrajectoryDistribution(t, mean, var, self.model.n_human)


def joint_marginals(
    g: Graph, values: Any, keys: Sequence[int]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Laplace marginals of ``eps`` and, jointly with it, of each key in ``keys``.

    From ``gtsam.Marginals``; when gtsam's elimination declares the system indeterminate
    (it does for some stiff, well-posed chains of 500 phase states) the same quantities
    come from the dense Gauss-Newton Hessian (``GaussianFactorGraph.hessian``), inverted
    by its eigendecomposition.

    Returns
    -------
    cov_eps : array, shape (rank, rank)
    cov_keys : array, shape (n_keys, d, d)
    cross : array, shape (n_keys, d, rank)
        ``Cov(key, eps)``.
    """
    gtsam = _gtsam()
    w_key = _keys()[0]
    rank = g.problem.rank
    dims = [values.atVector(k).size for k in keys]
    try:
        marginals = gtsam.Marginals(g.graph, values)
        if not keys:
            return marginals.marginalCovariance(w_key), np.zeros((0, 0, 0)), np.zeros((0, 0, rank))
        blocks = [marginals.jointMarginalCovariance(gtsam.KeyVector([w_key, k])) for k in keys]
        cov_eps = blocks[0].at(w_key, w_key)
        cov_keys = np.stack([b.at(k, k) for b, k in zip(blocks, keys, strict=True)])
        cross = np.stack([b.at(k, w_key) for b, k in zip(blocks, keys, strict=True)])
        return cov_eps, cov_keys, cross
    except RuntimeError:
        pass
    ordering = gtsam.Ordering()
    for k in [w_key, *keys]:
        ordering.push_back(k)
    hessian, _ = g.graph.linearize(values).hessian(ordering)
    vals, vecs = np.linalg.eigh(0.5 * (hessian + hessian.T))
    if vals.min() <= 0:
        raise ValueError("The smoothed posterior is not positive definite (degenerate graph)")
    cov = (vecs / vals) @ vecs.T
    if not keys:
        return cov[:rank, :rank], np.zeros((0, 0, 0)), np.zeros((0, 0, rank))
    d = dims[0]
    starts = rank + d * np.arange(len(keys))
    idx = starts[:, None] + np.arange(d)[None, :]
    cov_keys = cov[idx[:, :, None], idx[:, None, :]]
    cross = cov[idx, :rank]
    return cov[:rank, :rank], cov_keys, cross


def _task_smooth(
    name: str, g: Graph, values: Any, iterations: int, log_evidence: float
) -> TaskSmooth:
    """Read the MAP and the joint marginals (weights with each anchor) out of gtsam."""
    w_key, x_key, a_key = _keys()
    problem = g.problem
    eps = values.atVector(w_key)
    L = problem.factor
    if g.timing == "constant" and g.alpha is not None:
        keys = []
        state_mean = np.array([[g.alpha]])
    else:
        keys = [a_key] if g.timing == "constant" else [x_key(i) for i in range(problem.t.size)]
        state_mean = np.stack([values.atVector(k) for k in keys])
    cov_eps, state_cov, cross_eps = joint_marginals(g, values, keys)
    if not keys:
        state_cov, cross_eps = np.zeros((1, 1, 1)), np.zeros((1, 1, problem.rank))
    state_cross = cross_eps @ L.T
    cov_h = L @ cov_eps @ L.T
    return TaskSmooth(
        name,
        problem.model,
        g.timing,
        problem.t.copy() if g.timing == "variable" else np.zeros(1),
        state_mean,
        0.5 * (state_cov + np.swapaxes(state_cov, 1, 2)),
        state_cross,
        problem.weights_h(eps),
        0.5 * (cov_h + cov_h.T),
        log_evidence,
        problem.n_observed,
        iterations,
    )


def smooth_task(
    model: InteractionProMP,
    t: FloatArray,
    y: FloatArray,
    *,
    name: str = "task",
    timing: str = "variable",
    alpha: float | None = None,
    init_states: FloatArray | None = None,
    init_weights_h: FloatArray | None = None,
    segment: int = DEFAULT_SEGMENT,
    **options: Any,
) -> TaskSmooth:
    """Batch-smooth one task's observations (see :func:`smooth`).

    Constant timing with alpha unknown starts Levenberg-Marquardt at every node of the
    alpha grid (:func:`phasefilter.phase_posterior`) with at least 1e-3 of the best node's
    posterior and keeps the best MAP: the joint posterior of alpha and the weights can have
    near-equal modes a cell apart, and one start finds either.
    """
    problem = make_problem(model, t, y, **options)
    g = build_graph(problem, timing, init_states, init_weights_h, alpha, segment)
    if timing == "constant" and alpha is None:
        best = None
        for start in _grid_modes(model, t, y):
            g.initial.update(_keys()[2], np.array([start]))
            values, iterations = optimize(g)
            if best is None or g.graph.error(values) < g.graph.error(best[0]):
                best = (values, iterations)
        values, iterations = best
    else:
        values, iterations = optimize(g)
    return _task_smooth(name, g, values, iterations, laplace_log_evidence(g, values))


def _grid_modes(model: InteractionProMP, t: FloatArray, y: FloatArray) -> FloatArray:
    """Start alphas: grid nodes within ``START_LOG_RATIO`` of the grid posterior's best."""
    from phasefilter.grid import phase_posterior

    post = phase_posterior(model, t, y)
    return post.alphas[post.log_prob >= post.log_prob.max() - START_LOG_RATIO]


# ================================================================== results
@dataclass(frozen=True, eq=False)
class SmoothResult:
    """A recorded session smoothed under every task of a library.

    Attributes
    ----------
    names : tuple of str
    method : {"batch", "fixed-lag"}
    timing : {"variable", "constant"}
    tasks : dict of str to TaskSmooth
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(task | session)``. Batch: each task's Laplace-approximate
        evidence (:func:`laplace_log_evidence`) plus the library's log prior. Fixed-lag:
        the forward Kalman filter's evidence (the fixed-lag smoother has none of its own).
    session : Session
    """

    names: tuple[str, ...]
    method: str
    timing: str
    tasks: dict[str, TaskSmooth]
    log_probabilities: FloatArray
    session: Session

    @property
    def task(self) -> str:
        """The most probable task."""
        return self.names[int(np.argmax(self.log_probabilities))]

    @property
    def probabilities(self) -> dict[str, float]:
        """``p(task | session)`` per task."""
        p = np.exp(self.log_probabilities)
        return dict(zip(self.names, p.tolist(), strict=True))

    @property
    def log_evidence(self) -> dict[str, float]:
        """Each task's log evidence ``log p(session | task)``."""
        return {n: self.tasks[n].log_evidence for n in self.names}

    def _task(self, task: str | None) -> TaskSmooth:
        task = self.task if task is None else task
        if task not in self.tasks:
            raise ValueError(f"Expected task as one of {list(self.names)}, got {task!r}")
        return self.tasks[task]

    def phase(self, t: ArrayLike, task: str | None = None) -> tuple[FloatArray, FloatArray]:
        """Mean and std of the phase at times ``t`` (s) under ``task`` (default the best)."""
        return self._task(task).phase(t)

    @property
    def weights(self) -> WeightPosterior:
        """Weight posterior of the best task, jointly with the timing at the last sample."""
        return self._task(None).weight_posterior(-1)

    def weight_posterior(self, task: str | None = None) -> WeightPosterior:
        """Weight posterior of ``task`` with the timing at the last sample."""
        return self._task(task).weight_posterior(-1)

    def predict(
        self, t: ArrayLike, task: str | None = None, include_noise: bool = False
    ) -> TrajectoryDistribution:
        """Smoothed trajectory distribution (human and robot DoFs) at times ``t`` (s)."""
        return self._task(task).predict(t, include_noise)

    def __repr__(self) -> str:
        p = ", ".join(f"{n}={v:.3g}" for n, v in self.probabilities.items())
        return (
            f"SmoothResult(method={self.method!r}, timing={self.timing!r}, "
            f"n_samples={self.session.n_samples}, task={self.task!r}, p: {p})"
        )

    # ------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the smoothed moments (not the models) to a versioned ``.npz``, atomically.

        Holds per task the anchors, timing moments, weight moments and evidence, plus the
        session and, on a grid of 200 times over the session, the phase mean/std and the
        predicted mean/std of every DoF. :func:`load_result` reads it back with a library.
        """
        from phasefilter import io

        arrays: dict[str, Any] = {
            "log_probabilities": self.log_probabilities,
            "session/t": self.session.t,
            "session/y": self.session.y,
        }
        if self.session.robot is not None:
            arrays["session/robot"] = self.session.robot
        grid = np.linspace(0.0, max(self.session.duration, 1e-6), 200)
        arrays["grid/t"] = grid
        for k, name in enumerate(self.names):
            ts = self.tasks[name]
            for key in ("t", "state_mean", "state_cov", "state_cross"):
                arrays[f"task{k}/{key}"] = getattr(ts, key)
            arrays[f"task{k}/weights_mean"] = ts.weights_mean
            arrays[f"task{k}/weights_cov"] = ts.weights_cov
            arrays[f"task{k}/phase_mean"], arrays[f"task{k}/phase_std"] = ts.phase(grid)
            dist = ts.predict(grid)
            arrays[f"task{k}/predict_mean"], arrays[f"task{k}/predict_std"] = dist.mean, dist.std
        meta = {
            "names": list(self.names),
            "method": self.method,
            "timing": self.timing,
            "log_evidence": [self.tasks[n].log_evidence for n in self.names],
            "n_observed": [self.tasks[n].n_observed for n in self.names],
            "iterations": [self.tasks[n].iterations for n in self.names],
            "session_metadata": self.session.metadata,
        }
        return io.save_archive(path, RESULT_KIND, RESULT_VERSION, arrays, meta)


def load_result(path: str | os.PathLike[str], library: TaskLibrary) -> SmoothResult:
    """Read a :meth:`SmoothResult.save` file; ``library`` supplies the models by name."""
    from phasefilter import io

    arrays, header = io.load_archive(path, RESULT_KIND, (RESULT_VERSION,))
    try:
        names = tuple(header["names"])
        missing = [n for n in names if n not in library]
        if missing:
            raise ValueError(f"Expected a library with the tasks {missing} of {path}")
        tasks = {}
        for k, name in enumerate(names):
            keys = ("t", "state_mean", "state_cov", "state_cross", "weights_mean", "weights_cov")
            io.require_arrays(arrays, tuple(f"task{k}/{key}" for key in keys), path)
            tasks[name] = TaskSmooth(
                name,
                library[name],
                header["timing"],
                *(arrays[f"task{k}/{key}"] for key in keys),
                float(header["log_evidence"][k]),
                int(header["n_observed"][k]),
                int(header["iterations"][k]),
            )
        session = Session(
            arrays["session/t"],
            arrays["session/y"],
            header.get("session_metadata", {}),
            arrays.get("session/robot"),
        )
        return SmoothResult(
            names, header["method"], header["timing"], tasks, arrays["log_probabilities"], session
        )
    except (KeyError, IndexError, TypeError) as exc:
        raise ValueError(f"Cannot read {path}: incomplete SmoothResult ({exc})") from exc


# ================================================================== front end
def _as_library(library_or_model: TaskLibrary | InteractionProMP) -> TaskLibrary:
    if isinstance(library_or_model, TaskLibrary):
        return library_or_model
    if isinstance(library_or_model, InteractionProMP):
        return TaskLibrary({"task": library_or_model})
    raise TypeError(
        "Expected library_or_model as a TaskLibrary or an InteractionProMP, got "
        f"{type(library_or_model).__name__}"
    )


def smooth(
    library_or_model: TaskLibrary | InteractionProMP,
    session: Session,
    method: str = "batch",
    *,
    lag: float = DEFAULT_LAG,
    timing: str = "variable",
    alpha: float | None = None,
    segment: int = DEFAULT_SEGMENT,
    progress: bool = False,
    **options: Any,
) -> SmoothResult:
    """Smooth a recorded session under every task: task, phase over time, weights, robot.

    Parameters
    ----------
    library_or_model : TaskLibrary or InteractionProMP
        A single model is smoothed as a one-task library named ``"task"``.
    session : Session
        Times in seconds since onset (>= 0), the library's human DoFs, NaN = not seen.
    method : {"batch", "fixed-lag"}
        ``"batch"``: Levenberg-Marquardt over the whole session, initialised from the
        forward Kalman filter; tasks compared by their Laplace-approximate evidence.
        ``"fixed-lag"``: every sample's timing as :class:`FixedLagSmoother` knew it ``lag``
        seconds after it (its weight-timing correlation dropped), the weights from the
        last update and the task probabilities of the forward Kalman filter.
    lag : float
        Fixed-lag window (s).
    timing : {"variable", "constant"}
        A phase state per sample (speed may change, unknown onset) or the paper's single
        alpha (batch only).
    alpha : float, optional
        ``timing="constant"``: a known alpha (the phase is then known).
    segment : int
        Samples per gtsam factor (speed only; the result does not depend on it).
    progress : bool
        Progress bar over tasks.
    **options
        ``onset_std``, ``rate_noise``, ``rate_std``: as for the Kalman filter.

    Returns
    -------
    SmoothResult
    """
    from phasefilter.online import filter_session

    library = _as_library(library_or_model)
    method = check_choice(method, "method", METHODS)
    timing = check_choice(timing, "timing", TIMINGS)
    segment = check_int(segment, "segment", minimum=1)
    lag = check_scalar(lag, "lag", minimum=0.0, strict_min=True)
    if alpha is not None:
        if timing != "constant":
            raise ValueError("Expected alpha only with timing='constant' (a known alpha)")
        alpha = check_scalar(alpha, "alpha", minimum=0.0, strict_min=True)
    if method == "fixed-lag" and timing != "variable":
        raise ValueError("Expected timing='variable' with method='fixed-lag'")
    unknown = set(options) - set(KalmanBank.option_names)
    if unknown:
        raise TypeError(
            f"Unexpected options {sorted(unknown)}; smooth takes {list(KalmanBank.option_names)}"
        )
    forward = filter_session(library, session, "kalman", **options)  # validates the session
    if session.n_samples == 0 or not np.isfinite(session.y).any():
        raise ValueError("Expected a session with at least one observed sample")
    if method == "fixed-lag":
        return _smooth_fixed_lag(library, session, lag, forward, progress, options)
    tasks = {}
    names = library.names
    steps = enumerate(names)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(list(steps), desc="smoothing", unit="task")
    for k, name in steps:
        tasks[name] = smooth_task(
            library[name],
            session.t,
            session.y,
            name=name,
            timing=timing,
            alpha=alpha,
            init_states=forward.filtered_mean[:, k, :2],
            init_weights_h=forward.filtered_mean[-1, k, 2:],
            segment=segment,
            **options,
        )
    evidence = np.array([tasks[n].log_evidence for n in names])
    return SmoothResult(
        names, method, timing, tasks, log_normalize(evidence + library.log_prior), session
    )


# ================================================================= fixed lag
class FixedLagSmoother:
    """Online fixed-lag smoothing: ``update(t, y)`` as :class:`phasefilter.OnlineFilter`.

    One ``gtsam.IncrementalFixedLagSmoother`` per task holds the phase states of the last
    ``lag`` seconds and the weights (their key is re-stamped at every update so it never
    leaves the window); older states are marginalised. Each update revises the recent past
    (:meth:`window`). Task probabilities come from a forward Kalman filter bank run
    alongside (the smoother has no evidence of its own).

    Parameters
    ----------
    library : TaskLibrary
    lag : float
        Window length (s).
    **options
        ``onset_std``, ``rate_noise``, ``rate_std`` as for the Kalman filter.
    """

    def __init__(self, library: TaskLibrary, lag: float = DEFAULT_LAG, **options: Any) -> None:
        from phasefilter.online import OnlineFilter

        if not isinstance(library, TaskLibrary):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        self.lag = check_scalar(lag, "lag", minimum=0.0, strict_min=True)
        self.library = library
        self.options = dict(options)
        self._forward = OnlineFilter(library, "kalman", **options)
        self._tasks = [_LagTask(library[n], self.lag, options) for n in library.names]

    def __repr__(self) -> str:
        return (
            f"FixedLagSmoother(n_tasks={len(self._tasks)}, lag={self.lag:.3g} s, "
            f"n_samples={self._forward.belief.n_samples})"
        )

    @property
    def belief(self) -> Any:
        """The latest :class:`phasefilter.Belief`."""
        return self._belief if hasattr(self, "_belief") else self._forward.belief

    def update(self, t: float, y: ArrayLike) -> Any:
        """Add one sample (seconds since onset; NaN = not seen); returns a Belief.

        The belief's phase and alpha are the smoother's at ``t``; its task probabilities
        the forward filter's.
        """
        from phasefilter.online import Belief

        forward = self._forward.update(t, y)
        t = float(t)
        y = np.asarray(y, dtype=np.float64)
        maps = {}
        for name, task in zip(self.library.names, self._tasks, strict=True):
            task.update(t, y)
            mean, cov = task.latest()
            maps[name] = PhaseMap.from_gaussian(t, mean, cov, task.model.duration)
        self._belief = Belief(
            t, forward.n_samples, forward.names, forward.log_probabilities, "fixed-lag", maps
        )
        return self._belief

    def window(self, task: str | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The revised recent past of ``task``: times, phase means and stds in the window."""
        name = self.belief.names[int(np.argmax(self.belief.log_probabilities))]
        name = name if task is None else task
        if name not in self.library:
            raise ValueError(f"Expected task as one of {list(self.library.names)}, got {name!r}")
        return self._tasks[self.library.index(name)].window()

    def weights(self, task: str) -> tuple[FloatArray, FloatArray]:
        """Current mean and covariance of ``task``'s human weights."""
        return self._tasks[self.library.index(task)].weights()


class _LagTask:
    """One task's incremental fixed-lag smoother."""

    def __init__(self, model: InteractionProMP, lag: float, options: dict[str, Any]) -> None:
        self.model, self.lag, self.options = model, lag, options
        self.t: list[float] = []
        self.problem: TaskProblem | None = None
        self.smoother: Any = None
        self.last = np.zeros(2)
        self.retired: dict[int, tuple[FloatArray, FloatArray]] = {}

    def _problem(self, t: float, y: FloatArray) -> TaskProblem:
        return make_problem(self.model, np.array([t]), y[None, :], **self.options)

    def update(self, t: float, y: FloatArray) -> None:
        gtsam = _gtsam()
        w_key, x_key, _ = _keys()
        i = len(self.t)
        factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        if i == 0:
            first = self._problem(t, y)
            self.base = first
            params = gtsam.ISAM2Params()
            params.relinearizeSkip = 1
            # QR: Cholesky declares the stiff phase chain of a badly fitting task indeterminate
            params.setFactorization("QR")
            self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag, params)
            factors.add(gtsam.PriorFactorVector(w_key, np.zeros(first.rank), _unit(first.rank)))
            factors.add(
                gtsam.PriorFactorVector(
                    x_key(0),
                    first.prior_mean,
                    gtsam.noiseModel.Gaussian.Covariance(first.prior_cov),
                )
            )
            values.insert(w_key, np.zeros(first.rank))
            values.insert(x_key(0), first.prior_mean.copy())
            x_new = first.prior_mean.copy()
            problem = first
            states, local = np.array([0]), np.array([0])
            whitener = np.zeros((0, 2, 2))
        else:
            dt = t - self.t[-1]
            x_new = np.array([self.last[0] + np.exp(self.last[1]) * dt, self.last[1]])
            values.insert(x_key(i), x_new)
            t_pair = np.array([self.t[-1], t])
            y_pair = np.vstack([np.full(y.shape, np.nan), y])
            problem = TaskProblem(
                self.model,
                t_pair,
                y_pair,
                self.base.factor,
                self.base.prior_mean,
                self.base.prior_cov,
                self.base.rate_noise,
            )
            states, local = np.array([i - 1, i]), np.array([0, 1])
            whitener = motion_whitener(
                problem, clipped_log_rate(problem, self.last[1:2]), np.array([dt])
            )
        rows = np.arange(problem.n_observed)
        if states.size > 1 or rows.size:
            factors.add(segment_factor(problem, local, rows, whitener, states))
        stamps.insert((w_key, t))
        stamps.insert((x_key(i), t))
        # keep the estimates of the states this update will marginalise
        for j, tj in enumerate(self.t):
            if j not in self.retired and tj < t - self.lag:
                self.retired[j] = self._marginal(j)
        self.smoother.update(factors, values, stamps)
        self.t.append(t)
        self.last = self.smoother.calculateEstimateVector(x_key(i))

    def _marginal(self, j: int) -> tuple[FloatArray, FloatArray]:
        _, x_key, _ = _keys()
        return (
            self.smoother.calculateEstimateVector(x_key(j)),
            self.smoother.marginalCovariance(x_key(j)),
        )

    def latest(self) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the newest phase state."""
        return self._marginal(len(self.t) - 1)

    def window(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Phase states still in the window: times, z means and z stds."""
        live = [j for j in range(len(self.t)) if j not in self.retired]
        stats = [self._marginal(j) for j in live]
        z = np.array([m[0] for m, _ in stats])
        z_std = np.sqrt(np.array([c[0, 0] for _, c in stats]))
        return np.array([self.t[j] for j in live]), z, z_std

    def weights(self) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the human weights."""
        w_key, _, _ = _keys()
        eps = self.smoother.calculateEstimateVector(w_key)
        cov = self.smoother.marginalCovariance(w_key)
        L = self.base.factor
        return self.base.weights_h(eps), L @ cov @ L.T

    def states(self) -> tuple[FloatArray, FloatArray]:
        """Each state's last estimate: retired ones as they left, live ones now."""
        out = [self.retired.get(j) or self._marginal(j) for j in range(len(self.t))]
        return np.stack([m for m, _ in out]), np.stack([c for _, c in out])


def _smooth_fixed_lag(
    library: TaskLibrary,
    session: Session,
    lag: float,
    forward: Any,
    progress: bool,
    options: dict[str, Any],
) -> SmoothResult:
    smoother = FixedLagSmoother(library, lag, **options)
    steps = range(session.n_samples)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="fixed-lag smoothing", unit="sample")
    for j in steps:
        smoother.update(session.t[j], session.y[j])
    tasks = {}
    for k, name in enumerate(library.names):
        lag_task = smoother._tasks[k]
        mean, cov = lag_task.states()
        w_mean, w_cov = lag_task.weights()
        tasks[name] = TaskSmooth(
            name,
            library[name],
            "variable",
            session.t.copy(),
            mean,
            cov,
            np.zeros((mean.shape[0], 2, w_mean.size)),
            w_mean,
            0.5 * (w_cov + w_cov.T),
            float(forward.log_evidence[k]),
            int(np.sum(~np.isnan(session.y))),
        )
    return SmoothResult(
        library.names,
        "fixed-lag",
        "variable",
        tasks,
        forward.log_probabilities[-1].copy(),
        session,
    )
