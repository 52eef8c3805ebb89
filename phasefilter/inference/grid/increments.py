"""The per-sample evidence of alpha-grid hypotheses: one Kalman step per sample (SPEC 5).

By the chain rule a hypothesis' log-likelihood of a stream is the sum of each sample's
predictive log-likelihood given the earlier ones. The recursive grid
(:class:`phasefilter.inference.grid.bank.GridBank`) adds them as samples arrive; the batch alpha
posterior needs them one by one only when the timing evidence is tempered sample by sample
(:mod:`phasefilter.model.correlation`), and the choice of the correlation time streams
held-out demonstrations through many grids at once (:func:`stream_increments`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import structured_update
from phasefilter._core.types import FloatArray
from phasefilter.model.correlation import timing_weights

if TYPE_CHECKING:
    from phasefilter.model.promp import InteractionModel


def grid_step(
    basis: Callable[[FloatArray], FloatArray],
    rate: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    noise_var: FloatArray,
    t: float | FloatArray,
    y: FloatArray,
    d2: FloatArray | None = None,
    source: NDArray[np.intp] | None = None,
    out: tuple[FloatArray, FloatArray] | None = None,
    psi: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One sample's Kalman update of every grid hypothesis' human-weight Gaussian.

    Parameters
    ----------
    basis : callable, ``basis(z) -> psi`` of shape (B, N)
    rate : array, shape (B,)
        Phase rate ``alpha / D_nom`` of each hypothesis (1/s).
    mean : array, shape (B_in, n_human * n_basis)
    cov : array, shape (B_in, n_human * n_basis, n_human * n_basis)
        The Gaussians before the sample (``B_in = B`` unless ``source`` is given).
    noise_var : array, shape (B, n_human)
    t : float, or array shape (B,) (a sample per hypothesis)
    y : array, shape (n_human,), or (B, n_human) with the same components observed in
        every row (NaN = not observed; some component observed)
    d2 : array, shape (B,), optional
        Filled with the innovation distances (see :func:`structured_update`).
    source : array of int, shape (B,), optional
        Hypothesis ``b`` continues the input's Gaussian ``source[b]`` (default: ``b``).
    out : (array (B, n), array (B, n, n)), optional
        Buffers for the updated Gaussians (C-contiguous, not aliasing the input).
    psi : array, shape (B, N), optional
        ``basis(rate * t)``, when the caller has it already.

    Returns
    -------
    mean, cov, increment
        The updated Gaussians and each one's predictive log-likelihood of ``y``, (B,).
    """
    dofs = np.flatnonzero(~np.isnan(y if y.ndim == 1 else y[0]))
    if psi is None:
        psi = basis(rate * t)  # (B, N)
    n_basis = psi.shape[1]
    picked = mean if source is None else mean[source]
    blocks = picked.reshape(picked.shape[0], picked.shape[1] // n_basis, n_basis)[:, dofs, :]
    observed = y[..., dofs] if y.ndim == 2 else y[dofs][None, :]
    residual = observed - np.einsum("bn,bmn->bm", psi, blocks)
    no_lead = np.empty((psi.shape[0], dofs.size, 0))
    return structured_update(
        mean,
        cov,
        no_lead,
        psi,
        dofs * n_basis,
        residual,
        noise_var[:, dofs],
        d2=d2,
        source=source,
        out=out,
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
    models: Sequence[InteractionModel],
    t: FloatArray,
    y: FloatArray,
    alphas: Sequence[FloatArray],
) -> list[FloatArray]:
    """Each sample's predictive log-likelihood given the earlier ones, per grid value.

    The samples are taken in time order (ties in the given order), as a stream would
    arrive; their sum over samples is :func:`grid_log_likelihood` (chain rule). All models'
    grids run through the stream in one pass.

    Parameters
    ----------
    models : sequence of InteractionModel, sharing one basis
    t : array, shape (n_obs,)
    y : array, shape (n_obs, n_human), NaN = not observed
    alphas : sequence of array, shape (n_alpha_k,), one grid per model

    Returns
    -------
    list of array, shape (n_obs, n_alpha_k)
        Row j is sample j's increment (0 where nothing of it is observed).
    """
    n_h = models[0].n_human * models[0].n_basis
    sizes = [a.shape[0] for a in alphas]
    rows = np.repeat(np.arange(len(models)), sizes)
    order = np.argsort(t, kind="stable")
    increments = stream_increments(
        models[0].basis,
        np.concatenate([a / m.duration for m, a in zip(models, alphas, strict=True)]),
        np.stack([m.mean[:n_h] for m in models])[rows],
        np.stack([m.cov[:n_h, :n_h] for m in models])[rows],
        np.stack([m.noise_var[: m.n_human] for m in models])[rows],
        np.broadcast_to(t[order], (rows.size, t.shape[0])),
        np.broadcast_to(y[order], (rows.size, *y.shape)),
    )
    out = np.empty((t.shape[0], rows.size))
    out[order] = increments.T
    bounds = np.cumsum([0, *sizes])
    return [out[:, bounds[k] : bounds[k + 1]] for k in range(len(models))]


def grid_timing_log_likelihood(
    models: Sequence[InteractionModel],
    t: FloatArray,
    y: FloatArray,
    alphas: Sequence[FloatArray],
) -> list[FloatArray | None]:
    """Per model the tempered evidence of every grid value, (n_alpha_k,); None if untempered.

    ``sum_j w_j log p(y_j | y_<j, alpha)`` with the timing weights ``w_j`` of the model's
    correlation time (:func:`phasefilter.model.correlation.timing_weights`); the models
    with ``noise_time`` 0 get None (their posterior is the untempered one).
    """
    tempered = [k for k, m in enumerate(models) if m.noise_time > 0.0]
    out: list[FloatArray | None] = [None] * len(models)
    if not tempered:
        return out
    observed = ~np.isnan(y)
    parts = grid_increments([models[k] for k in tempered], t, y, [alphas[k] for k in tempered])
    for k, increments in zip(tempered, parts, strict=True):
        out[k] = timing_weights(t, observed, models[k].noise_time) @ increments
    return out
