"""Exact batch Gaussian conditioning and log-likelihood, written plainly (SPEC section 4).

This module is the reference every faster path in the package is tested against. It
builds the full observation matrix ``H`` and uses dense linear algebra without tricks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

FloatArray = NDArray[np.float64]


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
