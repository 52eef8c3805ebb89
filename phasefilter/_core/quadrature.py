"""Quadrature over a Gaussian timing and Gaussians conditioned on its nodes.

Gauss-Hermite nodes and weights of a 2-D Gaussian ``(z, log zdot)``, a closed-form
pseudo-inverse of symmetric 2 x 2 matrices, and the exact conditional of a jointly Gaussian
vector given the timing fixed at each node. The phase map's constructors and the compiled
forecast over a timing belief share them (SPEC section 9).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial.hermite_e import hermegauss

from phasefilter._core.types import FloatArray

#: Gauss-Hermite rule with 5 nodes per dimension (exact for polynomials up to degree 9).
#: Against Monte Carlo over a Kalman posterior, the predicted std of the human DoFs was
#: off by up to 19 % with 3 nodes, 5 % with 5 and 2 % with 7 (tests/test_online.py).
GH_NODES, GH_WEIGHTS = hermegauss(5)
GH_WEIGHTS = GH_WEIGHTS / GH_WEIGHTS.sum()


def gauss_hermite_points(mean: FloatArray, cov: FloatArray, order: int = 5) -> FloatArray:
    """The ``order`` x ``order`` Gauss-Hermite nodes of a 2-D Gaussian, shape (..., order**2, 2).

    ``mean`` (..., 2) and ``cov`` (..., 2, 2) may stack several Gaussians. The nodes' weights
    are :func:`gauss_hermite_weights`, in row-major order. A singular covariance (e.g. a known
    onset) is allowed: the factor comes from an eigendecomposition.
    """
    vals, vecs = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
    factor = vecs * np.sqrt(np.maximum(vals, 0.0))[..., None, :]
    return mean[..., None, :] + gauss_hermite_grid(order) @ np.swapaxes(factor, -1, -2)


@functools.cache
def gauss_hermite_grid(order: int) -> FloatArray:
    """The ``order`` x ``order`` standard nodes in row-major order, shape (order**2, 2)."""
    x = GH_NODES if order == 5 else hermegauss(order)[0]
    grid = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)
    grid.flags.writeable = False
    return grid


def gauss_hermite_weights(order: int = 5) -> FloatArray:
    """The weights of :func:`gauss_hermite_points`' nodes, shape (order**2,), summing to 1."""
    w = hermegauss(order)[1]
    w = np.outer(w, w).reshape(-1)
    return w / w.sum()


#: Relative cutoff of :func:`pinv_symmetric` (numpy's ``pinv`` default).
PINV_RCOND = 1e-15


def pinv_symmetric(cov: FloatArray) -> FloatArray:
    """Pseudo-inverse of symmetric positive semi-definite matrices, shape (..., d, d).

    ``numpy.linalg.pinv(cov, hermitian=True)`` (eigenvalues below ``PINV_RCOND`` of the
    largest dropped); for 2 x 2 matrices (a timing ``(z, log zdot)``) in closed form, which
    a prediction over a stack of timing Gaussians calls per component: the adjugate over the
    determinant, and ``cov / trace^2`` for a matrix of rank one (a known phase or rate).
    """
    if cov.shape[-2:] != (2, 2):
        return np.linalg.pinv(cov, hermitian=True)
    if cov.ndim == 2:  # one matrix (a Kalman filter's timing): in floats
        a, b, c = float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1])
        trace, det = a + c, a * c - b * b
        if det > PINV_RCOND * trace * trace:
            return np.array([[c, -b], [-b, a]]) / det
        return cov / trace**2 if trace > 0.0 else np.zeros((2, 2))
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    trace, det = a + c, a * c - b * b
    # the smaller eigenvalue over the larger is about det / trace^2 when it is tiny
    regular = det > PINV_RCOND * trace * trace
    adjugate = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2)
    safe_det = np.where(regular, det, 1.0)[..., None, None]
    safe_trace = np.where(trace > 0.0, trace, 1.0)[..., None, None]
    rank_one = np.where((trace > 0.0)[..., None, None], cov / safe_trace**2, 0.0)
    return np.where(regular[..., None, None], adjugate / safe_det, rank_one)


def condition_on_nodes(
    mean_w: FloatArray,
    cov_w: FloatArray | None,
    mean_s: FloatArray,
    cov_s: FloatArray,
    cross: FloatArray,
    nodes: FloatArray,
) -> tuple[FloatArray, FloatArray | None]:
    """Gaussian ``w`` given a jointly Gaussian timing ``s`` fixed at each node (exact).

    Parameters
    ----------
    mean_w, cov_w : arrays, shapes (n_w,) and (n_w, n_w); ``cov_w`` None: means only (a
        robot mean needs no covariance, and forming it is most of the work)
    mean_s, cov_s : arrays, shapes (d,) and (d, d); a singular ``cov_s`` is allowed
    cross : array, shape (d, n_w)
        ``Cov(s, w)``.
    nodes : array, shape (n_nodes, d)

    Every argument may carry the same leading axes (a stack of Gaussians), and so do the
    results.

    Returns
    -------
    means : array, shape (n_nodes, n_w)
    cov : array, shape (n_w, n_w), or None without ``cov_w``
        The conditional covariance (the same at every node), symmetrised.
    """
    # the gain's transpose, pinv(cov_s) Cov(s, w): contiguous, for the products below
    gain_t = pinv_symmetric(cov_s) @ cross
    means = mean_w[..., None, :] + (nodes - mean_s[..., None, :]) @ gain_t
    if cov_w is None:
        return means, None
    cov = cov_w - np.swapaxes(cross, -1, -2) @ gain_t
    return means, 0.5 * (cov + np.swapaxes(cov, -1, -2))
