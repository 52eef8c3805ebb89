"""The per-sample evidence of alpha-grid hypotheses: one Kalman step per sample (SPEC 5).

By the chain rule a hypothesis' log-likelihood of a stream is the sum of each sample's
predictive log-likelihood given the earlier ones. The recursive grid
(:class:`phasefilter.inference.grid.GridBank`) adds them as samples arrive; the batch alpha
posterior needs them one by one only when the timing evidence is tempered sample by sample
(:mod:`phasefilter.model.correlation`), and the choice of the correlation time streams
held-out demonstrations through many grids at once (:func:`stream_increments`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from phasefilter._kernels import structured_update
from phasefilter.model.correlation import timing_weights

if TYPE_CHECKING:
    from phasefilter.model.promp import InteractionProMP

FloatArray = NDArray[np.float64]


def grid_step(
    basis: Callable[[FloatArray], FloatArray],
    rate: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    noise_var: FloatArray,
    t: float | FloatArray,
    y: FloatArray,
    d2: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One sample's Kalman update of every grid hypothesis' human-weight Gaussian.

    Parameters
    ----------
    basis : callable, ``basis(z) -> psi`` of shape (B, N)
    rate : array, shape (B,)
        Phase rate ``alpha / D_nom`` of each hypothesis (1/s).
    mean : array, shape (B, n_human * n_basis)
    cov : array, shape (B, n_human * n_basis, n_human * n_basis)
    noise_var : array, shape (B, n_human)
    t : float, or array shape (B,) (a sample per hypothesis)
    y : array, shape (n_human,), or (B, n_human) with the same components observed in
        every row (NaN = not observed; some component observed)
    d2 : array, shape (B,), optional
        Filled with the innovation distances (see :func:`structured_update`).

    Returns
    -------
    mean, cov, increment
        The updated Gaussians and each one's predictive log-likelihood of ``y``, (B,).
    """
    dofs = np.flatnonzero(~np.isnan(y if y.ndim == 1 else y[0]))
    psi = basis(rate * t)  # (B, N)
    n_basis = psi.shape[1]
    blocks = mean.reshape(mean.shape[0], -1, n_basis)[:, dofs, :]  # (B, m, N)
    observed = y[..., dofs] if y.ndim == 2 else y[dofs][None, :]
    residual = observed - np.einsum("bn,bmn->bm", psi, blocks)
    no_lead = np.empty((psi.shape[0], dofs.size, 0))
    return structured_update(
        mean, cov, no_lead, psi, dofs * n_basis, residual, noise_var[:, dofs], d2=d2
    )


def stream_increments(
    basis: Callable[[FloatArray], FloatArray],
    rate: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    noise_var: FloatArray,
    t: FloatArray,
    y: FloatArray,
) -> FloatArray:
    """Each sample's predictive log-likelihood given the earlier ones, per hypothesis.

    Hypothesis b sees its own stream ``t[b], y[b]`` (in the given order), so the grids of
    several models can run through several streams in one pass.

    Parameters
    ----------
    basis, rate, mean, cov, noise_var
        As :func:`grid_step` (B hypotheses).
    t : array, shape (B, J)
    y : array, shape (B, J, n_human); at each step j the same components are observed in
        every row (a step with none observed is skipped)

    Returns
    -------
    array, shape (B, J)
        Sample j's increment for hypothesis b (0 where nothing is observed).
    """
    out = np.zeros(t.shape)
    for j in range(t.shape[1]):
        if not np.isnan(y[0, j]).all():
            mean, cov, out[:, j] = grid_step(basis, rate, mean, cov, noise_var, t[:, j], y[:, j])
    return out


def grid_increments(
    model: InteractionProMP, t: FloatArray, y: FloatArray, alphas: FloatArray
) -> FloatArray:
    """Each sample's predictive log-likelihood given the earlier ones, per grid value.

    The samples are taken in time order (ties in the given order), as a stream would
    arrive; their sum over samples is :func:`grid_log_likelihood` (chain rule).

    Returns
    -------
    array, shape (n_obs, n_alpha)
        Row j is sample j's increment (0 where nothing of it is observed).
    """
    n_h = model.n_human * model.n_basis
    A = alphas.shape[0]
    order = np.argsort(t, kind="stable")
    out = np.empty((t.shape[0], A))
    out[order] = stream_increments(
        model.basis,
        alphas / model.duration,
        np.repeat(model.mean[None, :n_h], A, axis=0),
        np.repeat(model.cov[None, :n_h, :n_h], A, axis=0),
        np.repeat(model.noise_var[None, : model.n_human], A, axis=0),
        np.broadcast_to(t[order], (A, t.shape[0])),
        np.broadcast_to(y[order], (A, *y.shape)),
    ).T
    return out


def grid_timing_log_likelihood(
    model: InteractionProMP, t: FloatArray, y: FloatArray, alphas: FloatArray
) -> FloatArray | None:
    """The tempered evidence of every grid value, shape (n_alpha,); None if ``noise_time`` is 0.

    ``sum_j w_j log p(y_j | y_<j, alpha)`` with the timing weights ``w_j`` of the model's
    correlation time (:func:`phasefilter.model.correlation.timing_weights`).
    """
    if model.noise_time <= 0.0:
        return None
    weights = timing_weights(t, ~np.isnan(y), model.noise_time)
    return weights @ grid_increments(model, t, y, alphas)
