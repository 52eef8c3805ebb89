"""One sample's time update, Kalman update and tempering of every mixture component.

The three steps of a component (:func:`phasefilter.inference.kalman.bank.time_update`,
:func:`phasefilter._core.kernels.structured_update`,
:func:`phasefilter.model.correlation.temper_timing`) each read and write its whole
``(n, n)`` covariance; with up to a hundred components of ``n = 62`` states at the start of
a trial that traffic, not the arithmetic, is most of the update. Compiled, they run in one
pass per component (:func:`phasefilter._core.update_jit.step_kernel`: the predicted
covariance lives in a scratch matrix only); the predicted covariances the update needs
afterwards, of the few components it iterates or keeps (:func:`predicted_rows`), are
formed again for those rows alone. Without numba the three numpy steps run one after the
other. Both give the separate steps' result (the compiled one to the bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import _compiled_step, structured_update, writable
from phasefilter._core.types import FloatArray
from phasefilter.inference.kalman.bank import N_PHASE_STATES, time_update
from phasefilter.inference.kalman.iterated import linearisation_errors, writable_centres
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.correlation import SINGULAR, temper_timing


@dataclass(frozen=True, slots=True)
class Step:
    """The components after one sample (all arrays over the components, in order).

    Attributes
    ----------
    mean, cov : arrays, shapes (B, n) and (B, n, n)
        Updated and tempered.
    plain_mean : array, shape (B, n)
        The updated means before the tempering.
    loglik, d2 : arrays, shape (B,)
        Predictive log-likelihood and squared innovation distance of the sample.
    errors : array, shape (B,)
        The plain update's linearisation error
        (:func:`phasefilter.inference.kalman.iterated.linearisation_errors`).
    """

    mean: FloatArray
    cov: FloatArray
    plain_mean: FloatArray
    loglik: FloatArray
    d2: FloatArray
    errors: FloatArray


def predicted_means(mean: FloatArray, dt: FloatArray) -> FloatArray:
    """The means moved on by ``dt`` (s, per component): ``z += exp(log zdot) dt``."""
    if _compiled_step() is not None:  # numba's exp, as the compiled time update's
        from phasefilter._core import update_jit

        return update_jit.predicted_means(writable(mean), writable(dt))
    out = mean.copy()
    out[:, 0] += np.exp(mean[:, 1]) * dt
    return out


#: A stack of covariances, or two read as one (the rows a spawn appends, not yet copied
#: after the others): shapes (B, n, n), or (B_old, n, n) and (B - B_old, n, n).
Covariances = FloatArray | tuple[FloatArray, FloatArray]


def joined(cov: Covariances) -> FloatArray:
    """The stack ``cov`` stands for, as one array."""
    return np.concatenate(cov) if isinstance(cov, tuple) else cov


def covariance_rows(cov: Covariances, rows: NDArray[np.intp]) -> FloatArray:
    """Rows ``rows`` of the stack ``cov`` stands for, shape (len(rows), n, n)."""
    if not isinstance(cov, tuple):
        return cov[rows]
    old, new = cov
    out = np.empty((rows.size, *old.shape[1:]))
    first = rows < old.shape[0]
    out[first], out[~first] = old[rows[first]], new[rows[~first] - old.shape[0]]
    return out


def predicted_rows(
    mean: FloatArray,
    cov: Covariances,
    rate_noise: FloatArray,
    rate_cap: FloatArray,
    dt: FloatArray,
    rows: NDArray[np.intp],
) -> FloatArray:
    """The predicted covariances of components ``rows`` only, shape (len(rows), n, n)."""
    picked = covariance_rows(cov, rows)
    return time_update(mean[rows], picked, rate_noise[rows], rate_cap[rows], dt[rows])[1]


def predict_and_update(
    basis: GaussianBasis,
    mean: FloatArray,
    predicted: FloatArray,
    cov: Covariances,
    dt: FloatArray,
    rate_noise: FloatArray,
    rate_cap: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    offsets: NDArray[np.intp],
    residual: FloatArray,
    noise: FloatArray,
    weight: FloatArray,
) -> Step:
    """Every component moved on by ``dt``, updated on one sample and tempered by ``weight``.

    Parameters
    ----------
    basis : GaussianBasis
    mean, cov : array (B, n), and Covariances
        The components before the time update (``cov`` one stack, or the old rows and
        those a spawn appended).
    predicted : array, shape (B, n)
        ``predicted_means(mean, dt)``: where the observation rows were taken.
    dt, rate_noise, rate_cap : arrays, shape (B,)
        Each component's time step (s; 0: it does not move), rate noise (1/s) and log-rate
        variance cap (:func:`~phasefilter.inference.kalman.bank.time_update`).
    lead, psi, offsets, residual, noise
        The sample's observation rows and residuals at ``predicted``
        (:func:`~phasefilter._core.kernels.structured_update`).
    weight : array, shape (B,)
        Timing weights of the tempering (1: the plain update).
    """
    kernel = _compiled_step()
    B, n = mean.shape
    if kernel is not None:
        out = Step(np.empty((B, n)), np.empty((B, n, n)), np.empty((B, n)), *np.empty((3, B)))
        old, new = cov if isinstance(cov, tuple) else (cov, np.empty((0, n, n)))
        ok = kernel(
            writable(predicted),
            writable(old),
            writable(new),
            writable(dt),
            writable(rate_noise),
            writable(rate_cap),
            writable(lead),
            writable(psi),
            writable(offsets, np.int64),
            writable(residual),
            writable(np.broadcast_to(noise, residual.shape)),
            writable(weight),
            SINGULAR,
            writable_centres(basis),
            basis._step,
            float(basis.width),
            basis.outside == "clamp",
            out.mean,
            out.cov,
            out.plain_mean,
            out.loglik,
            out.d2,
            out.errors,
        )
        if ok:
            return out
    # numpy (or an innovation covariance the reference's clear error should name)
    _, prior_cov = time_update(mean, joined(cov), rate_noise, rate_cap, dt)
    d2 = np.empty(B)
    new_mean, new_cov, loglik = structured_update(
        predicted, prior_cov, lead, psi, offsets, residual, noise, d2=d2
    )
    plain = new_mean.copy()
    dofs = (offsets - N_PHASE_STATES) // basis.n_basis
    errors = linearisation_errors(basis, predicted, plain, lead, psi, dofs, offsets, noise)
    temper_timing(predicted, prior_cov, new_mean, new_cov, weight)
    return Step(new_mean, new_cov, plain, loglik, d2, errors)


def warm_up_step() -> None:
    """Load (or compile) the fused step now, not at the first sample."""
    if _compiled_step() is None:
        return
    basis = GaussianBasis(2)
    mean, cov, one = np.zeros((1, 4)), np.eye(4)[None], np.ones(1)
    predict_and_update(
        basis, mean, predicted_means(mean, one), cov, one, one, one, np.zeros((1, 1, 2)),
        np.ones((1, 2)), np.array([2]), np.zeros((1, 1)), np.ones((1, 1)), 0.5 * one,
    )  # fmt: skip
