"""Iterated (Gauss-Newton) measurement updates where one linearisation is not enough.

An extended Kalman update linearises ``h(s) = psi(z)^T w_d`` at the predicted mean. For a
small step that is right to first order. For a large one (a person far faster than the
prior, a phase far behind the samples) the updated mean can land where the linear model no
longer describes ``h``, and the single update overshoots. On the calibration's "beyond the
demos" trials one sample of a person 2.5x faster than the prior mean moved the Kalman
filter's phase from 0.16 to 0.48 (truth 0.31) and its alpha from 1.9 to 16; the outlier
gate then kept out every later sample as implausible, and the filter sat at phase 1 with a
std of 0.003 while the truth went from 0.54 to 0.95.

After each update the linearisation error at the updated mean,
``e = h(s+) - [h(s-) + H (s+ - s-)]``, is compared with the noise. Where
``sum_d e_d^2 / R_d`` exceeds :data:`TOLERANCE` times the observed components, the update is
iterated (Gauss-Newton, the iterated EKF): relinearise at the iterate ``s_i``, residual
``y - h(s_i) - H_i (s- - s_i)``, update from the prior again, at most
:data:`MAX_ITERATIONS` times. Its fixed point is the mode of the posterior with the exact
``h`` (tested: the gradient of the negative log posterior vanishes there). Every other
filter keeps its one update, so wherever the linear model holds the filter is the EKF it
was (to the bit). The predictive likelihood (the task evidence) stays the one of the
linearisation at the prior.

Only hypotheses that carry weight are iterated: a filter whose posterior share (its log
weight against the log-sum of all, every task's) is below :data:`MIN_SHARE` keeps its plain
update. On the toy trials at constant speed every filter the check flagged belonged to a
wrong task, 10 to 40 000 nats below the total, and iterating them (mostly all
:data:`MAX_ITERATIONS` steps: a filter that cannot explain the sample has no settled mode
near it) took the default mixture's update from 0.65 to 1.63 ms median. Such a filter
weighs in every output by at most its share; should later samples bring its weight back,
its updates are iterated from then on. With the share rule, on the same trials (3080
updates each) neither the Kalman filter nor the mixture iterated any update.

Iterating every update instead (3 Gauss-Newton steps, always) was measured too: "beyond the
demos" 0.700 -> 0.800 phase coverage, but constant speed 0.933 -> 0.867 (30 trials each).
"""

from __future__ import annotations

import functools

import numpy as np

from phasefilter._core import kernels as _kernels
from phasefilter._core.kernels import innovation_covariance, structured_update
from phasefilter._core.types import FloatArray, IntArray
from phasefilter.model.basis import GaussianBasis

#: Iterate where the summed squared linearisation error exceeds this many noise variances per
#: observed component. On NuiSI protocol 2 (skeleton noise of centimetres) the Kalman filter
#: then iterated 3 of 4347 updates; on the toy calibration at constant speed (5 mm noise) 29 %
#: of its updates had a task iterated before the :data:`MIN_SHARE` rule, mostly the wrong
#: tasks' filters, and its rows stayed as they were (10 % with a tolerance of 100, for the
#: same coverage).
TOLERANCE = 1.0
#: Most Gauss-Newton steps (the first, plain update counted). Undamped steps can overshoot
#: back and forth before they settle: a filter at phase 0.15 (std 0.1) given the mean
#: movement's sample at 0.35 went 0.87 (the plain update) -> 0.11 -> 0.40 -> ... and was
#: within 1e-12 of the mode by the 10th step, at 0.34 of it (in the mode condition's units)
#: after the 5th.
MAX_ITERATIONS = 10
#: Iterating stops once no filter's phase moves by more than this.
PHASE_STEP = 1e-9
#: Filters with a smaller posterior share keep their plain update (see the module's text).
MIN_SHARE = 1e-4


def observation_rows(
    basis: GaussianBasis, mean: FloatArray, dofs: IntArray, n_lead: int = 2
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Predicted observation and the parts of its Jacobian at the state means.

    Parameters
    ----------
    basis : GaussianBasis
    mean : array, shape (n_filters, n_lead + n_human * n_basis)
        States ``[z, <n_lead - 1 more timing entries>, w_H]``.
    dofs : array of int, shape (m,)
        The observed human DoFs.
    n_lead : int
        Timing entries before the weights (the phase first).

    Returns
    -------
    h : array, shape (n_filters, m)
        ``psi(z)^T w_d`` for the m observed DoFs.
    lead : array, shape (n_filters, m, n_lead)
        The Jacobian on the timing entries: ``dpsi(z)^T w_d``, then zeros.
    psi : array, shape (n_filters, n_basis)
        ``psi(z)``, the Jacobian on the weight block of each observed DoF.
    """
    n = mean.shape[0]
    kernel = _kernels.compiled_observation_rows()
    if kernel is not None and n_lead >= 1:  # one compiled pass: bases, derivative, rows
        h, lead = np.empty((n, dofs.size)), np.empty((n, dofs.size, n_lead))
        psi = np.empty((n, basis.n_basis))
        kernel(
            _kernels.writable(mean),
            _kernels.writable(n_lead + dofs * basis.n_basis, np.int64),
            n_lead,
            writable_centres(basis),
            basis._step,
            float(basis.width),
            basis.outside == "clamp",
            h,
            lead,
            psi,
        )
        return h, lead, psi
    psi, dpsi = basis.value_and_derivative(mean[:, 0])  # (n, N)
    weights = mean[:, n_lead:].reshape(n, -1, basis.n_basis)[:, dofs, :]
    lead = np.zeros((n, dofs.size, n_lead))
    lead[:, :, 0] = np.einsum("kn,kmn->km", dpsi, weights)
    return np.einsum("kn,kmn->km", psi, weights), lead, psi


@functools.cache
def writable_centres(basis: GaussianBasis) -> FloatArray:
    """The basis' centres as a writable copy for the kernel (the basis holds them read-only)."""
    return np.array(basis.centres)


def linear_prediction(
    prior_mean: FloatArray,
    mean: FloatArray,
    h: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    dofs: IntArray,
    n_basis: int,
) -> FloatArray:
    """``h(s-) + H (s - s-)``: what the linearisation at ``prior_mean`` says ``h(mean)`` is.

    Shapes as in :func:`observation_rows`; ``prior_mean`` and ``mean`` (n_filters, n).
    """
    n_lead = lead.shape[2]
    step = mean - prior_mean
    w = step[:, n_lead:].reshape(step.shape[0], -1, n_basis)[:, dofs, :]
    return h + np.einsum("kml,kl->km", lead, step[:, :n_lead]) + np.einsum("kn,kmn->km", psi, w)


def linearisation_error(
    basis: GaussianBasis,
    prior_mean: FloatArray,
    mean: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    dofs: IntArray,
) -> FloatArray:
    """``h(mean) - [h(prior) + H (mean - prior)]``, shape (n_filters, m).

    With ``h = psi(z)^T w``: ``(psi(z+) - psi(z-))^T w+ - dpsi(z-)^T w- (z+ - z-)``, so only
    the bases at the updated phases are new (``lead``, ``psi``: the Jacobian at the prior,
    :func:`observation_rows`; the timing entries other than the phase do not enter ``h``).
    """
    n_lead = lead.shape[2]
    weights = mean[:, n_lead:].reshape(mean.shape[0], -1, basis.n_basis)[:, dofs, :]
    moved = basis(mean[:, 0]) - psi
    return np.einsum("kn,kmn->km", moved, weights) - lead[:, :, 0] * (
        mean[:, :1] - prior_mean[:, :1]
    )


def linearisation_errors(
    basis: GaussianBasis,
    prior_mean: FloatArray,
    mean: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    dofs: IntArray,
    offsets: IntArray,
    noise: FloatArray,
) -> FloatArray:
    """``sum_d e_d^2 / noise_d`` of :func:`linearisation_error`, shape (n_filters,).

    One compiled pass per filter (:func:`phasefilter._core.kernels.linearisation_errors`: the
    check runs on every update, and its numpy form's calls cost more than the sums); the
    numpy form without numba. ``offsets``: the observed DoFs' weight blocks, ``noise``
    (n_filters, m) their variances; the rest as :func:`linearisation_error`.
    """
    clamp = basis.outside == "clamp"
    errors = _kernels.linearisation_errors(
        prior_mean[:, 0],
        mean,
        offsets,
        psi,
        lead[:, :, 0],
        noise,
        basis.centres,
        basis.centres[1] - basis.centres[0],
        basis.width,
        clamp,
    )
    if errors is None:
        errors = (linearisation_error(basis, prior_mean, mean, lead, psi, dofs) ** 2 / noise).sum(1)
    return errors


def iterated_update(
    basis: GaussianBasis,
    prior_mean: FloatArray,
    prior_cov: FloatArray,
    mean: FloatArray,
    cov: FloatArray,
    y: FloatArray,
    dofs: IntArray,
    offsets: IntArray,
    noise: FloatArray,
    rows: tuple[FloatArray, FloatArray, FloatArray],
    log_weight: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The update ``(mean, cov)`` with the filters whose linearisation failed iterated.

    Parameters
    ----------
    basis : GaussianBasis
    prior_mean, prior_cov : arrays, shapes (n_filters, n) and (n_filters, n, n)
        The predicted states the update started from.
    mean, cov : arrays, the same shapes
        The plain (one-linearisation) update.
    y : array, shape (n_human,)
        The sample; ``dofs`` its observed components.
    dofs, offsets : arrays of int, shape (m,)
        Observed human DoFs and their weight blocks' first state index.
    noise : array, shape (n_filters, m)
        Observation noise variances.
    rows : tuple
        :func:`observation_rows` at ``prior_mean`` (what the plain update used).
    log_weight : array, shape (n_filters,)
        The filters' posterior log weights after this sample, over all tasks (any common
        offset); shares below :data:`MIN_SHARE` are not iterated.

    Returns
    -------
    mean, cov
        The inputs themselves when no filter needed iterating; otherwise new arrays.
    """
    bad = failed_linearisations(basis, prior_mean, mean, y, dofs, offsets, noise, rows, log_weight)
    if bad.size == 0:
        return mean, cov
    x, p_new = iterate(
        basis,
        prior_mean[bad],
        prior_cov[bad],
        mean[bad],
        y,
        dofs,
        offsets,
        noise[bad],
        tuple(r[bad] for r in rows),
    )
    mean, cov = mean.copy(), cov.copy()
    mean[bad], cov[bad] = x, p_new
    return mean, cov


def failed_linearisations(
    basis: GaussianBasis,
    prior_mean: FloatArray,
    mean: FloatArray,
    y: FloatArray,
    dofs: IntArray,
    offsets: IntArray,
    noise: FloatArray,
    rows: tuple[FloatArray, FloatArray, FloatArray],
    log_weight: FloatArray,
    errors: FloatArray | None = None,
) -> IntArray:
    """The filters (indices) whose plain update :func:`iterated_update` iterates.

    Arguments as :func:`iterated_update`'s (``mean``: the plain update's means); ``errors``:
    their :func:`linearisation_errors` when already computed (the mixture's fused step).
    """
    _, lead0, psi0 = rows  # h at the prior is not needed: see linearisation_error
    error = errors
    if error is None:
        error = linearisation_errors(basis, prior_mean, mean, lead0, psi0, dofs, offsets, noise)
    bad = np.flatnonzero(error > TOLERANCE * dofs.size)
    if bad.size:  # the share only where the linearisation failed (most updates: nowhere)
        share = log_weight[bad] - np.logaddexp.reduce(log_weight)
        bad = bad[share >= np.log(MIN_SHARE)]
    return bad


def iterate(
    basis: GaussianBasis,
    x0: FloatArray,
    p0: FloatArray,
    x: FloatArray,
    y: FloatArray,
    dofs: IntArray,
    offsets: IntArray,
    noise: FloatArray,
    rows: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """Gauss-Newton steps of some filters from their prior ``(x0, p0)`` and plain update ``x``.

    Shapes (b, n), (b, n, n), (b, n); ``noise`` (b, m); ``rows``: :func:`observation_rows`
    of these b filters at ``x0`` (what made ``x``). Returns the iterated means and
    covariances.

    Where the bases hold the start pose (a phase below 0) the model is flat in the phase and
    has a kink at 0: a step from just inside lands outside, and the flat model there sends
    the next step back (seen at a trial's first sample: 0 -> -0.05 -> 0 -> ... for 46
    components, every step a full update). Once every phase is back within
    :data:`PHASE_STEP` of its value two steps before, the iteration stops and each filter
    keeps whichever of the two iterates has the higher exact posterior density
    (:func:`neg_log_posterior`), with the covariance of the step that made it.
    """
    n_lead = rows[1].shape[2]
    made = (rows[1], rows[2], y[dofs][None, :] - rows[0])  # the step that made x
    p_new = p_prev = None
    before = None  # the iterate before x
    for _ in range(MAX_ITERATIONS - 1):
        h, lead, psi = observation_rows(basis, x, dofs, n_lead)
        # the residual of the model linearised at x, about the prior mean
        residual = y[dofs][None, :] - linear_prediction(x, x0, h, lead, psi, dofs, basis.n_basis)
        x_new, p_step, _ = structured_update(x0, p0, lead, psi, offsets, residual, noise)
        moved = np.abs(x_new[:, 0] - x[:, 0]).max()
        p_prev, p_new = p_new, p_step
        if moved <= PHASE_STEP:
            return x_new, p_new
        if before is not None and np.abs(x_new[:, 0] - before[:, 0]).max() <= PHASE_STEP:
            # a two-cycle: x (made with p_prev) against x_new (made with p_new)
            h_new = observation_rows(basis, x_new, dofs, n_lead)[0]
            cost = [
                neg_log_posterior(p0, offsets, y[dofs] - h_at, noise, *step)
                for h_at, step in ((h, made), (h_new, (lead, psi, residual)))
            ]
            new = cost[1] <= cost[0]
            return np.where(new[:, None], x_new, x), np.where(new[:, None, None], p_new, p_prev)
        before, x, made = x, x_new, (lead, psi, residual)
    return x, p_new


def neg_log_posterior(
    p0: FloatArray,
    offsets: IntArray,
    misfit: FloatArray,
    noise: FloatArray,
    lead: FloatArray,
    psi: FloatArray,
    residual: FloatArray,
) -> FloatArray:
    """``-log p(x | y)`` up to a constant of Gauss-Newton iterates, array shape (b,).

    An iterate ``x = x0 + P0 H^T u`` with ``u = S^-1 r`` (``S = H P0 H^T + R`` of its step's
    rows ``lead``, ``psi`` and residual ``r``) has the prior term
    ``(x - x0)^T P0^-1 (x - x0) = u^T (S - R) u``: no ``n x n`` solve. ``misfit`` (b, m) is
    ``y - h(x)`` with the exact ``h``; ``noise`` (b, m) the noise variances.
    """
    S = innovation_covariance(p0, lead, psi, offsets, noise)
    u = np.linalg.solve(S, residual[:, :, None])[..., 0]
    prior = np.einsum("br,br->b", u, residual) - np.einsum("br,br->b", u * noise, u)
    return 0.5 * ((misfit**2 / noise).sum(axis=1) + prior)
