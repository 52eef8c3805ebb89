"""The Laplace posterior at a graph's MAP: each task's evidence and the joint marginals.

The Gauss-Newton Hessian of the whitened factors at the MAP (``gtsam.Marginals``, or the
dense Hessian where gtsam's elimination declares a stiff but well-posed chain
indeterminate) gives the posterior covariances and ``log p(session | task)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.inference.smoother.factors import graph_keys
from phasefilter.inference.smoother.problem import gtsam_module

if TYPE_CHECKING:
    from phasefilter.inference.smoother.problem import Graph


def laplace_log_evidence(g: Graph, values: Any) -> float:
    """``log p(y)`` by the Laplace approximation at ``values`` (exact for a linear graph).

    ``log p(y, x*) + d/2 log 2 pi - 1/2 log det(J^T J)``, with ``J`` the whitened Jacobian of
    every factor at ``x*`` (the Gauss-Newton Hessian) and ``d`` the number of unknowns.
    """
    linear = g.graph.linearize(values)
    dim = sum(values.atVector(k).size for k in values.keys())  # noqa: SIM118 (gtsam Values)
    # an explicit COLAMD ordering: the default one of ``eliminateMultifrontal()`` reported
    # well-conditioned systems here (eigenvalues 1 .. 1.6e7) as indeterminate
    ordering = gtsam_module().Ordering.ColamdGaussianFactorGraph(linear)
    try:
        logdet_r = linear.eliminateMultifrontal(ordering).logDeterminant()  # = 1/2 log det H
    except RuntimeError:  # "indeterminate" on some stiff but well-posed chains: go dense
        sign, logdet = np.linalg.slogdet(linear.hessian()[0])
        if sign <= 0:
            raise ValueError("The smoothed posterior is not positive definite") from None
        logdet_r = 0.5 * logdet
    log_joint = g.log_normalizer - g.graph.error(values)
    return float(log_joint + 0.5 * dim * np.log(2 * np.pi) - logdet_r)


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
    gtsam = gtsam_module()
    w_key = graph_keys()[0]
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
