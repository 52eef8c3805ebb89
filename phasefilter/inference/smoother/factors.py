"""The factors of a task's graph: their maths in numpy and their gtsam wrappers.

Observation factors ``y_id = psi(z_i)^T w_d + v`` (NaN components dropped) have analytic
Jacobians. Python callbacks dominate the cost, so the samples are grouped into segments
of :data:`phasefilter.inference.smoother.solve.DEFAULT_SEGMENT` and each segment is one factor
(observations plus the motion between its states). Every error is whitened in Python and
every Jacobian's shape is checked before gtsam sees it: a badly shaped Jacobian crashes
gtsam's bindings outright instead of raising.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray
from phasefilter.inference.kalman.bank import process_noise
from phasefilter.inference.robust import gate_threshold
from phasefilter.inference.smoother.problem import TaskProblem, gtsam_module

DT_FLOOR = 1e-3  # s: the motion noise of samples closer than this is that of DT_FLOOR
NOISE_RATE_SPREAD = 3.0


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
    if dt.size == 0:  # a one-sample session has no step
        return np.zeros((0, 2, 2))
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
    noise: Any = None,
) -> Any:
    """A ``gtsam.CustomFactor`` around a whitened Python error.

    ``evaluate(values, want_jacobians)`` gets the keys' vectors in order and returns the
    error (n_error,) and, when asked, one Jacobian block (n_error, dims[i]) per key; both
    are validated here, so a mistake raises ``ValueError`` instead of crashing gtsam.
    ``noise``: unit noise (default), or e.g. :func:`gated_noise`.
    """
    gtsam = gtsam_module()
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

    noise = gtsam.noiseModel.Unit.Create(n_error) if noise is None else noise
    return gtsam.CustomFactor(noise, keys, error_function)


def gate_radius(n_error: int, gate: float) -> float:
    """The whitened error norm beyond which ``n_error`` rows count as an outlier.

    The square root of the gate's chi-square quantile (``sqrt(chdtri(n_error, gate))``), the
    online estimators' gate (:mod:`phasefilter.inference.robust`) in the factor graph.
    """
    return float(np.sqrt(gate_threshold(n_error, gate)))


#: gtsam's m-estimator of a robust observation factor. Truncated least squares is the gate:
#: Gaussian within :func:`gate_radius`, a constant cost (zero weight) beyond. Huber was
#: tried first: its bounded but non-zero pull let 2 spikes raise the batch phase RMSE up to
#: 4.9 times its clean twin's (12 sessions; truncated: at most 1.05 times).
ESTIMATOR = "TruncatedLeastSquares"


def gated_noise(n_error: int, gate: float) -> Any:
    """Unit noise under gtsam's ``ESTIMATOR`` (``noiseModel.Robust``) at the gate's radius."""
    gtsam = gtsam_module()
    estimator = getattr(gtsam.noiseModel.mEstimator, ESTIMATOR).Create(gate_radius(n_error, gate))
    return gtsam.noiseModel.Robust.Create(estimator, gtsam.noiseModel.Unit.Create(n_error))


def observation_factor(problem: TaskProblem, rows: NDArray[np.intp], key: int) -> Any:
    """One sample's observed rows as a robust factor over ``eps`` and its phase state.

    Parameters
    ----------
    rows : array of int, shape (m,)
        Rows (into ``problem.rows``) of one sample.
    key : int
        Number of that sample's phase-state key.
    """
    w_key, x_key, _ = graph_keys()
    n_error = rows.size

    def evaluate(values: list[FloatArray], jac: bool) -> tuple[FloatArray, list | None]:
        eps, x = values
        error, d_z, d_eps = observation_terms(problem, rows, np.full(n_error, x[0]), eps)
        if not jac:
            return error, None
        d_x = np.zeros((n_error, 2))
        d_x[:, 0] = d_z
        return error, [d_eps, d_x]

    noise = gated_noise(n_error, problem.gate)
    return custom_factor([w_key, x_key(int(key))], [problem.rank, 2], n_error, evaluate, noise)


#: A sample whose whitened error at the start values is below this fraction of the gate's
#: radius shares a Gaussian segment factor (equal to its robust factor while its error stays
#: inside the radius); the others get a robust factor each.
SUSPECT_FRACTION = 0.5


def suspect_samples(problem: TaskProblem, z: FloatArray, eps: FloatArray) -> NDArray[np.bool_]:
    """Which samples need a robust factor of their own, judged at the start values.

    Parameters
    ----------
    z : array, shape (n_samples,)
        Start phase of every sample.
    eps : array, shape (rank,)
        Start (whitened) weights.

    Returns
    -------
    array of bool, shape (n_samples,)
        True where the sample's whitened error norm is at least ``SUSPECT_FRACTION`` of
        the gate's radius for its number of observed components (or not finite); all False
        without a gate (``problem.gate`` 0).
    """
    sample = problem.rows[0]
    suspect = np.zeros(problem.t.size, dtype=bool)
    if sample.size == 0 or problem.gate <= 0:
        return suspect
    error, _, _ = observation_terms(problem, np.arange(sample.size), z[sample], eps)
    norm2 = np.bincount(sample, weights=error**2, minlength=problem.t.size)
    count = np.bincount(sample, minlength=problem.t.size)
    seen = count > 0
    limit = np.zeros(problem.t.size)
    limit[seen] = [SUSPECT_FRACTION * gate_radius(int(c), problem.gate) for c in count[seen]]
    suspect[seen] = ~(np.sqrt(norm2[seen]) < limit[seen])  # NaN counts as suspect
    return suspect


def sample_rows(problem: TaskProblem) -> list[tuple[int, NDArray[np.intp]]]:
    """``(sample, its observed rows)`` for every sample with an observation."""
    sample = problem.rows[0]
    cuts = np.flatnonzero(np.diff(sample)) + 1
    return [(int(sample[g[0]]), g) for g in np.split(np.arange(sample.size), cuts) if g.size]


def graph_keys() -> tuple[int, Callable[[int], int], int]:
    """Gtsam keys: the whitened weights ``w0``, phase state ``i`` (``x_i``), alpha ``a0``."""
    gtsam = gtsam_module()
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
    w_key, x_key, _ = graph_keys()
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
    problem: TaskProblem, rows: NDArray[np.intp], alpha: float | None = None, noise: Any = None
) -> Any:
    """One factor of observation rows under ``z = alpha t / D`` (alpha a variable or known).

    ``noise`` as in :func:`custom_factor` (robust for one sample's rows).
    """
    w_key, _, a_key = graph_keys()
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
    return custom_factor(keys, dims, n_error, evaluate, noise)


def row_segments(problem: TaskProblem, size: int) -> list[tuple[NDArray[np.intp], NDArray]]:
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


def unit_noise(dim: int) -> Any:
    """Gtsam's unit noise model of dimension ``dim``."""
    return gtsam_module().noiseModel.Unit.Create(dim)
