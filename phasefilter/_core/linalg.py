"""Fast, numerically careful linear algebra shared by the estimators.

Cholesky factors instead of inverses, symmetrised covariance updates, log space.
Everything here is checked in the tests against the plain reference in ``gaussian.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray

LOG_2PI = float(np.log(2.0 * np.pi))


class DegenerateCovarianceError(ValueError):
    """A covariance that must be positive definite is not (numerically)."""


def design_matrix(psi: FloatArray, observed: NDArray[np.bool_]) -> FloatArray:
    """Observation rows on the human weight blocks.

    Parameters
    ----------
    psi : array, shape (..., n_obs, n_basis)
        Bases at the phase of each observation (a leading batch axis, e.g. alphas, allowed).
    observed : array of bool, shape (n_obs, n_human)
        True where component d of observation j was seen.

    Returns
    -------
    H : array, shape (..., n_observed, n_human * n_basis)
        Row r is ``psi[j_r]`` placed in block ``d_r``; rows in row-major order of
        ``observed`` (the same order as :func:`phasefilter.testing.references.observation_matrix`).
    """
    n_human = observed.shape[1]
    n_basis = psi.shape[-1]
    j_idx, d_idx = np.nonzero(observed)
    n_rows = j_idx.shape[0]
    H = np.zeros(psi.shape[:-2] + (n_rows, n_human, n_basis))
    H[..., np.arange(n_rows), d_idx, :] = psi[..., j_idx, :]
    return H.reshape(psi.shape[:-2] + (n_rows, n_human * n_basis))


def cholesky(S: FloatArray, what: str = "innovation covariance") -> FloatArray:
    """Lower Cholesky factor of (a batch of) symmetric positive definite matrices."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError as exc:
        raise DegenerateCovarianceError(
            f"The {what} is not positive definite; increase the observation noise "
            "or the covariance regularisation"
        ) from exc


def gaussian_loglik_batched(residual: FloatArray, S: FloatArray) -> FloatArray:
    """``log N(residual; 0, S)`` for a batch.

    Parameters
    ----------
    residual : array, shape (..., m)
    S : array, shape (..., m, m)

    Returns
    -------
    array, shape (...)
    """
    m = residual.shape[-1]
    if m == 0:
        return np.zeros(residual.shape[:-1])
    L = cholesky(S)
    white = np.linalg.solve(L, residual[..., None])[..., 0]
    half_logdet = np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
    return -0.5 * (white**2).sum(axis=-1) - half_logdet - 0.5 * m * LOG_2PI


def lowrank_loglik_batched(residual: FloatArray, G: FloatArray, r_diag: FloatArray) -> FloatArray:
    """``log N(residual; 0, R + G G^T)`` with diagonal ``R``, without an (m, m) factorisation.

    With ``Gw = R^{-1/2} G`` and ``rw = R^{-1/2} residual`` the determinant lemma and the
    Woodbury identity give

        log det S = sum log r + log det(I + Gw^T Gw)
        res^T S^{-1} res = rw^T rw - b^T (I + Gw^T Gw)^{-1} b,   b = Gw^T rw

    where ``I + Gw^T Gw`` is (k, k) and has all eigenvalues >= 1 (well conditioned).
    Used with ``G = H L``, ``L L^T = Sigma_w``: the cost is linear in the number of
    observations m instead of cubic.

    Parameters
    ----------
    residual : array, shape (..., m)
    G : array, shape (..., m, k)
    r_diag : array, shape (m,), positive

    Returns
    -------
    array, shape (...)
    """
    m = residual.shape[-1]
    if m == 0:
        return np.zeros(residual.shape[:-1])
    Z = np.concatenate([G, residual[..., None]], axis=-1)
    return lowrank_loglik_stacked(Z, r_diag)


def lowrank_loglik_stacked(Z: FloatArray, r_diag: FloatArray) -> FloatArray:
    """:func:`lowrank_loglik_batched` of ``Z = [G | residual]``, shape (..., m, k + 1).

    ``Z`` is scaled in place by ``R^{-1/2}``. The Cholesky factor of
    ``[[I + Gw^T Gw, b], [b^T, 1 + rw^T rw]]`` holds ``log det(I + Gw^T Gw)`` in its first
    k diagonal entries and ``1 +`` the quadratic form as the square of its last one, so one
    factorisation gives both (the 1 keeps the matrix definite when the residual is zero).
    """
    m, k = Z.shape[-2], Z.shape[-1] - 1
    Z *= (1.0 / np.sqrt(r_diag))[:, None]  # in place: a second large temporary costs more
    inner = np.swapaxes(Z, -1, -2) @ Z  # (..., k + 1, k + 1)
    inner[..., np.arange(k + 1), np.arange(k + 1)] += 1.0
    L = cholesky(inner, "capacitance matrix I + G^T R^-1 G")
    diag = np.diagonal(L, axis1=-2, axis2=-1)
    quad = diag[..., k] ** 2 - 1.0
    logdet = np.log(r_diag).sum() + 2.0 * np.log(diag[..., :k]).sum(axis=-1)
    return -0.5 * quad - 0.5 * logdet - 0.5 * m * LOG_2PI


def kalman_update(
    mean: FloatArray, cov: FloatArray, H: FloatArray, y: FloatArray, r_diag: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """One Gaussian update with diagonal observation noise.

    Parameters
    ----------
    mean : array, shape (n,)
    cov : array, shape (n, n)
    H : array, shape (m, n)
    y : array, shape (m,)
    r_diag : array, shape (m,)
        Noise variances.

    Returns
    -------
    mean_new : array, shape (n,)
    cov_new : array, shape (n, n)
        ``cov - U^T U`` with ``U = L^{-1} H cov`` and ``L L^T = S``, symmetrised.
    loglik : float
        ``log N(y; H mean, S)``.
    """
    m = y.shape[0]
    if m == 0:
        return mean.copy(), cov.copy(), 0.0
    if m > mean.shape[0]:
        return _kalman_update_weight_space(mean, cov, H, y, r_diag)
    HC = H @ cov
    S = HC @ H.T + np.diag(r_diag)
    L = cholesky(S)
    # numpy's LAPACK only: mixing in scipy's separate BLAS threads right after numpy's
    # threaded products oversubscribes the cores (measured 30x slower on 2 cores).
    solved = np.linalg.solve(L, np.column_stack([HC, y - H @ mean]))
    U, white = solved[:, :-1], solved[:, -1]
    mean_new = mean + U.T @ white
    cov_new = cov - U.T @ U
    cov_new = 0.5 * (cov_new + cov_new.T)
    loglik = -0.5 * white @ white - np.log(np.diag(L)).sum() - 0.5 * m * LOG_2PI
    return mean_new, cov_new, float(loglik)


def _kalman_update_weight_space(
    mean: FloatArray, cov: FloatArray, H: FloatArray, y: FloatArray, r_diag: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """:func:`kalman_update` for more observed values than weights (m > n).

    With any square root ``cov = F F^T`` (from ``eigh``, so a singular prior is fine),
    ``G = R^{-1/2} H F`` and ``rw = R^{-1/2} (y - H mean)``, the capacitance
    ``C = I + G^T G`` is (n, n) with eigenvalues >= 1 and

        mean_new = mean + F C^{-1} G^T rw,     cov_new = F C^{-1} F^T,

    so memory and time are linear in m: dense sampling (10^4 samples) never forms an
    (m, m) innovation covariance. The log-likelihood is :func:`lowrank_loglik_batched`'s.
    """
    eigval, eigvec = np.linalg.eigh(0.5 * (cov + cov.T))
    F = eigvec * np.sqrt(np.clip(eigval, 0.0, None))
    scale = 1.0 / np.sqrt(r_diag)
    G = (H @ F) * scale[:, None]
    rw = (y - H @ mean) * scale
    n = mean.shape[0]
    capacitance = G.T @ G
    capacitance[np.arange(n), np.arange(n)] += 1.0
    L = cholesky(capacitance, "capacitance matrix I + G^T G")
    b = G.T @ rw
    c = np.linalg.solve(L, b)
    FLinvT = np.linalg.solve(L, F.T).T  # F L^{-T}
    mean_new = mean + FLinvT @ c
    cov_new = FLinvT @ FLinvT.T
    cov_new = 0.5 * (cov_new + cov_new.T)
    m = y.shape[0]
    quad = rw @ rw - c @ c
    logdet = np.log(r_diag).sum() + 2.0 * np.log(np.diag(L)).sum()
    return mean_new, cov_new, float(-0.5 * quad - 0.5 * logdet - 0.5 * m * LOG_2PI)


def batched_kalman_update(
    mean: FloatArray,
    cov: FloatArray,
    H: FloatArray,
    residual: FloatArray,
    r_diag: FloatArray,
    out: tuple[FloatArray, FloatArray] | None = None,
    HC: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One Gaussian update of a bank of B hypotheses on the same few observed components.

    Made for one sample at a time (m <= n_human rows): the triangular solve loops over the
    m rows, each step vectorised over the bank. The downdate ``cov - U^T U`` is computed
    as one product of ``U^T`` with ``U``, whose (i, j) and (j, i) entries are the same
    products summed in the same order, so the result stays exactly symmetric.

    Parameters
    ----------
    mean : array, shape (B, n)
    cov : array, shape (B, n, n), symmetric
    H : array, shape (B, m, n)
        Observation (or linearised observation) rows of each hypothesis.
    residual : array, shape (B, m)
        ``y - h(mean)`` of each hypothesis.
    r_diag : array, shape (m,) or (B, m)
        Noise variances.
    out : (array (B, n), array (B, n, n)), optional
        Buffers for the new mean and covariance (must not alias ``mean`` / ``cov``);
        avoids allocating a new (B, n, n) array for every sample.
    HC : array, shape (B, m, n), optional
        ``H @ cov`` when the caller can form it more cheaply (sparse rows).

    Returns
    -------
    mean_new : array, shape (B, n)
    cov_new : array, shape (B, n, n)
        ``cov - U^T U`` with ``U = L^{-1} H cov`` and ``L L^T = S = H cov H^T + R``.
    loglik : array, shape (B,)
        ``log N(residual; 0, S)``: the predictive log-likelihood increment.
    """
    m = residual.shape[-1]
    if HC is None:
        HC = H @ cov  # (B, m, n)
    S = HC @ np.swapaxes(H, -1, -2)
    S[:, np.arange(m), np.arange(m)] += r_diag
    L = cholesky(S)
    rhs = np.concatenate([HC, residual[:, :, None]], axis=2)  # (B, m, n + 1)
    solved = np.empty_like(rhs)
    for r in range(m):  # forward substitution over the m rows
        row = rhs[:, r, :]
        if r:
            row = row - (L[:, r, None, :r] @ solved[:, :r, :])[:, 0, :]
        solved[:, r, :] = row / L[:, r, r, None]
    U = np.ascontiguousarray(solved[:, :, :-1])
    Ut = np.ascontiguousarray(np.swapaxes(U, -1, -2))
    white = solved[:, :, -1]
    mean_out, cov_out = out if out is not None else (np.empty_like(mean), np.empty_like(cov))
    np.add(mean, (Ut @ white[:, :, None])[:, :, 0], out=mean_out)
    np.matmul(Ut, U, out=cov_out)
    np.subtract(cov, cov_out, out=cov_out)
    half_logdet = np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
    loglik = -0.5 * (white**2).sum(axis=-1) - half_logdet - 0.5 * m * LOG_2PI
    return mean_out, cov_out, loglik


def mixture_robot_mean(
    weights: FloatArray,
    basis: Callable[[FloatArray], FloatArray],
    phases: FloatArray,
    blocks: FloatArray,
) -> FloatArray:
    """``sum_c weights_c psi(z_c(t)) blocks_c^T``: a mixture's robot mean, shape (n_t, n_robot).

    Parameters
    ----------
    weights : array, shape (C,)
    basis : callable, ``basis(z) -> psi`` of shape ``z.shape + (N,)``
    phases : array, shape (C, n_t)
        Each component's phase at the query times (``PhaseMap.component_phases``).
    blocks : array, shape (C, n_robot, N)
        Each component's robot weight means.

    One matrix product over the (component, basis) pairs; the bases are evaluated time-major,
    (n_t, C, N), so that the product's left side needs no transposed copy, and the weights
    scale the (small) blocks, not the (n_t, C, N) bases.
    """
    C, n_t = phases.shape
    psi = basis(phases.T)  # (n_t, C, N)
    N = psi.shape[-1]
    right = (blocks * weights[:, None, None]).transpose(0, 2, 1).reshape(C * N, -1)
    return psi.reshape(n_t, C * N) @ right
