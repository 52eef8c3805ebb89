"""Exact batch Gaussian conditioning and log-likelihood, written plainly (SPEC section 4).

This module is the reference every faster path in the package is tested against. It
builds the full observation matrix ``H`` and uses dense linear algebra without tricks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from phasefilter._core.types import FloatArray


def observation_matrix(psi: FloatArray, observed: NDArray[np.bool_], n_dofs: int) -> FloatArray:
    """Rows of ``H`` for the observed components.

    Parameters
    ----------
    psi : array, shape (n_obs, n_basis)
        Bases at the phase of each observation.
    observed : array of bool, shape (n_obs, n_human)
        True where component d of observation j was seen. Human DoF d owns weight block d.
    n_dofs : int
        Total number of DoFs (human + robot); robot blocks stay zero.

    Returns
    -------
    H : array, shape (n_observed, n_dofs * n_basis)
        One row per observed component, in row-major order of ``observed``.
    """
    n_basis = psi.shape[1]
    rows = []
    for j, d in zip(*np.nonzero(observed), strict=True):
        row = np.zeros(n_dofs * n_basis)
        row[d * n_basis : (d + 1) * n_basis] = psi[j]
        rows.append(row)
    return np.array(rows).reshape(len(rows), n_dofs * n_basis)


def condition(
    mean: FloatArray, cov: FloatArray, H: FloatArray, y: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Condition ``N(mean, cov)`` on ``y = H w + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    mean : array, shape (n,)
    cov : array, shape (n, n)
    H : array, shape (m, n)
    y : array, shape (m,)
    R : array, shape (m, m)

    Returns
    -------
    mean_new : array, shape (n,)
    cov_new : array, shape (n, n)
    """
    if H.shape[0] == 0:
        return mean.copy(), cov.copy()
    S = R + H @ cov @ H.T
    K = linalg.solve(S, H @ cov, assume_a="pos").T
    mean_new = mean + K @ (y - H @ mean)
    cov_new = cov - K @ H @ cov
    return mean_new, 0.5 * (cov_new + cov_new.T)


def log_likelihood(y: FloatArray, mean: FloatArray, cov: FloatArray) -> float:
    """``log N(y; mean, cov)`` through a Cholesky factor.

    Parameters
    ----------
    y, mean : array, shape (m,)
    cov : array, shape (m, m), positive definite

    Returns
    -------
    float (0.0 for m = 0)
    """
    m = y.shape[0]
    if m == 0:
        return 0.0
    L = linalg.cholesky(cov, lower=True)
    r = linalg.solve_triangular(L, y - mean, lower=True)
    return float(-0.5 * (r @ r) - np.log(np.diag(L)).sum() - 0.5 * m * np.log(2 * np.pi))


def linearised_smoother_posterior(
    problem: object,
    obs_states: FloatArray,
    obs_eps: FloatArray,
    motion_states: FloatArray,
    whitener: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The dense Gaussian posterior of a smoother graph linearised at given points.

    Every factor of :mod:`phasefilter.inference.smoother` (unit prior on ``eps``, the phase
    prior, whitened observations, whitened motion) as rows of one least-squares system
    ``A x = b`` over ``x = [eps, x_0, .., x_{n-1}]``, solved densely: mean
    ``(A^T A)^-1 A^T b``, covariance ``(A^T A)^-1``.

    Parameters
    ----------
    problem : phasefilter.inference.smoother.TaskProblem
    obs_states : array, shape (n_samples, 2)
        Where each sample's observation is linearised (its phase is used).
    obs_eps : array, shape (n_samples, rank)
        The weights each sample's observation is linearised at.
    motion_states : array, shape (n_samples, 2)
        Where each step's motion is linearised (its start state; the step ends at the
        motion model's prediction from it).
    whitener : array, shape (n_samples - 1, 2, 2)

    Returns
    -------
    mean : array, shape (rank + 2 n_samples,)
    cov : array, shape (rank + 2 n_samples, rank + 2 n_samples)
    """
    from phasefilter.inference.smoother.factors import motion_terms, observation_terms

    t = problem.t  # type: ignore[attr-defined]
    n, r = t.size, problem.rank  # type: ignore[attr-defined]
    blocks_a, blocks_b = [], []

    def add(cols: dict[int, FloatArray], b: FloatArray) -> None:
        A = np.zeros((b.size, r + 2 * n))
        for col, block in cols.items():
            A[:, col : col + block.shape[1]] = block
        blocks_a.append(A)
        blocks_b.append(b)

    add({0: np.eye(r)}, np.zeros(r))
    W0 = np.linalg.inv(np.linalg.cholesky(problem.prior_cov))  # type: ignore[attr-defined]
    add({r: W0}, W0 @ problem.prior_mean)  # type: ignore[attr-defined]
    dt = np.diff(t)
    for i in range(n):
        rows = np.flatnonzero(problem.rows[0] == i)  # type: ignore[attr-defined]
        if rows.size:
            z0, eps0 = obs_states[i, 0], obs_eps[i]
            e0, d_z, d_eps = observation_terms(problem, rows, np.full(rows.size, z0), eps0)
            zcol = np.zeros((rows.size, 2))
            zcol[:, 0] = d_z
            add({0: d_eps, r + 2 * i: zcol}, -(e0 - d_z * z0 - d_eps @ eps0))
        if i + 1 < n:
            x_from = motion_states[i]
            x_to = np.array([x_from[0] + np.exp(x_from[1]) * dt[i], x_from[1]])
            e0, d_from, d_to = motion_terms(
                x_from[None], x_to[None], dt[i : i + 1], whitener[i : i + 1]
            )
            add(
                {r + 2 * i: d_from[0], r + 2 * i + 2: d_to[0]},
                -(e0[0] - d_from[0] @ x_from - d_to[0] @ x_to),
            )
    A, b = np.vstack(blocks_a), np.concatenate(blocks_b)
    info = A.T @ A
    return np.linalg.solve(info, A.T @ b), np.linalg.inv(info)
