"""Posterior over the temporal scaling alpha on a grid (SPEC section 5; the paper's method).

The grid is made of deterministic quantiles of the alpha prior, optionally widened. The
grid points are therefore themselves a (stratified) sample of a widened prior ``q``; the
prior mass of point k is the importance weight ``N(alpha_k; mu, s^2) / q(alpha_k)``,
normalised. With ``widen = 1`` all masses are equal and the posterior is the normalised
likelihood over a prior sample, as in the paper. Adding the prior density on top of a
quantile grid (as a literal reading of SPEC section 5 suggests) would count the prior twice.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special, stats

from phasefilter._linalg import (
    batched_kalman_update,
    design_matrix,
    gaussian_loglik_batched,
    lowrank_loglik_batched,
)
from phasefilter._validation import check_int, check_observations, check_scalar
from phasefilter.promp import InteractionProMP, TrajectoryDistribution, WeightPosterior

FloatArray = NDArray[np.float64]

DEFAULT_N_ALPHA = 25
DEFAULT_WIDEN = 1.5
MIN_ALPHA_FRACTION = 0.05


@dataclass(frozen=True, slots=True)
class AlphaGrid:
    """Grid of temporal scalings with their prior log-masses.

    Attributes
    ----------
    alphas : array, shape (n_alpha,)
        Increasing, positive.
    log_prior : array, shape (n_alpha,)
        Normalised log prior mass of each grid point.
    """

    alphas: FloatArray
    log_prior: FloatArray

    @property
    def n_alpha(self) -> int:
        """Number of grid points A."""
        return int(self.alphas.shape[0])


def alpha_grid(
    model: InteractionProMP, n_alpha: int = DEFAULT_N_ALPHA, widen: float = DEFAULT_WIDEN
) -> AlphaGrid:
    """Deterministic alpha grid from the model's prior (cached per prior and size).

    Parameters
    ----------
    model : InteractionProMP
    n_alpha : int
        Number of grid points A >= 1; A = 1 gives the prior mean.
    widen : float >= 1
        The grid is the ``(k + 0.5) / A`` quantiles of ``N(mu, (widen sigma)^2)``, so it
        covers the prior's tails; points are kept above ``0.05 mu``.

    Returns
    -------
    AlphaGrid
    """
    n_alpha = check_int(n_alpha, "n_alpha", minimum=1)
    widen = check_scalar(widen, "widen", minimum=1.0)
    return _alpha_grid(model.alpha_mean, model.alpha_std, n_alpha, widen)


@functools.lru_cache(maxsize=256)
def _alpha_grid(mu: float, sigma: float, n_alpha: int, widen: float) -> AlphaGrid:
    if n_alpha == 1:
        return AlphaGrid(np.array([mu]), np.zeros(1))
    levels = (np.arange(n_alpha) + 0.5) / n_alpha
    alphas = mu + widen * sigma * stats.norm.ppf(levels)
    alphas = np.maximum(alphas, MIN_ALPHA_FRACTION * mu)
    log_mass = stats.norm.logpdf(alphas, mu, sigma) - stats.norm.logpdf(alphas, mu, widen * sigma)
    log_mass -= special.logsumexp(log_mass)
    alphas.setflags(write=False)
    log_mass.setflags(write=False)
    return AlphaGrid(alphas, log_mass)


@dataclass(frozen=True, slots=True)
class PhasePosterior:
    """Posterior over the alpha grid for one task.

    Attributes
    ----------
    alphas : array, shape (n_alpha,)
    log_prior : array, shape (n_alpha,)
    log_likelihood : array, shape (n_alpha,)
        ``log p(y* | alpha_k, theta)``.
    log_prob : array, shape (n_alpha,)
        Normalised ``log p(alpha_k | y*)``.
    log_evidence : float
        ``log sum_k p(y* | alpha_k) p(alpha_k)`` (the marginal likelihood of the task).
    n_observed : int
        Scalar components the posterior is conditioned on.
    """

    alphas: FloatArray
    log_prior: FloatArray
    log_likelihood: FloatArray
    log_prob: FloatArray
    log_evidence: float
    n_observed: int

    @property
    def map_index(self) -> int:
        """Index of the most probable grid point."""
        return int(np.argmax(self.log_prob))

    @property
    def map_alpha(self) -> float:
        """``alpha*``: the most probable grid value."""
        return float(self.alphas[self.map_index])

    @property
    def map_log_likelihood(self) -> float:
        """``log p(y* | alpha*, theta)``, the paper's plug-in task score."""
        return float(self.log_likelihood[self.map_index])

    @property
    def prob(self) -> FloatArray:
        """Posterior probabilities, array shape (n_alpha,), summing to one."""
        return np.exp(self.log_prob)

    @property
    def mean(self) -> float:
        """Posterior mean of alpha."""
        return float(self.prob @ self.alphas)

    @property
    def std(self) -> float:
        """Posterior standard deviation of alpha."""
        return float(np.sqrt(max(self.prob @ (self.alphas - self.mean) ** 2, 0.0)))


def grid_log_likelihood(
    model: InteractionProMP, t: FloatArray, y: FloatArray, alphas: FloatArray
) -> tuple[FloatArray, int]:
    """``log p(y* | alpha_k)`` for every grid value at once (no loop over alphas).

    With fewer observed components than human weights the (n_obs, n_obs) innovation
    covariance ``H Sigma_HH H^T + Sigma_y`` is factorised directly; with more, the same
    likelihood is evaluated in weight space (:func:`lowrank_loglik_batched`), whose cost
    grows only linearly with the number of observations. Both are exact.

    Parameters
    ----------
    model : InteractionProMP
    t : array, shape (n_obs,)
    y : array, shape (n_obs, n_human), NaN = not observed
    alphas : array, shape (n_alpha,)

    Returns
    -------
    log_likelihood : array, shape (n_alpha,)
    n_observed : int
    """
    observed = ~np.isnan(y)
    n_obs = int(observed.sum())
    if n_obs == 0:
        return np.zeros(alphas.shape[0]), 0
    n_h = model.n_human * model.n_basis
    psi = model.basis(alphas[:, None] * t[None, :] / model.duration)  # (A, m, N)
    H = design_matrix(psi, observed)  # (A, n_obs, n_h)
    residual = y[observed][None, :] - H @ model.mean[:n_h]
    r_diag = model.noise_var[np.nonzero(observed)[1]]
    if n_obs > n_h:
        return lowrank_loglik_batched(residual, H @ model.human_cov_factor, r_diag), n_obs
    S = H @ model.cov[:n_h, :n_h] @ H.transpose(0, 2, 1)
    S[:, np.arange(n_obs), np.arange(n_obs)] += r_diag
    return gaussian_loglik_batched(residual, S), n_obs


def posterior_from_loglik(grid: AlphaGrid, loglik: FloatArray, n_observed: int) -> PhasePosterior:
    """Combine grid log-likelihoods with the grid's prior masses (log-sum-exp)."""
    joint = loglik + grid.log_prior
    evidence = float(special.logsumexp(joint))
    return PhasePosterior(
        grid.alphas, grid.log_prior, loglik, joint - evidence, evidence, n_observed
    )


def phase_posterior(
    model: InteractionProMP,
    t_obs: ArrayLike,
    y_obs: ArrayLike,
    n_alpha: int = DEFAULT_N_ALPHA,
    *,
    widen: float = DEFAULT_WIDEN,
    grid: AlphaGrid | None = None,
) -> PhasePosterior:
    """Posterior over the temporal scaling given human observations (SPEC section 5).

    Parameters
    ----------
    model : InteractionProMP
    t_obs : array_like, shape (n_obs,)
        Seconds since onset.
    y_obs : array_like, shape (n_obs, n_human)
        NaN marks occluded components; with nothing observed the posterior is the prior.
    n_alpha : int
        Grid size A (ignored when ``grid`` is given).
    widen : float
        Grid widening, see :func:`alpha_grid`.
    grid : AlphaGrid, optional
        A precomputed grid (e.g. shared across many calls).

    Returns
    -------
    PhasePosterior
    """
    if not isinstance(model, InteractionProMP):
        raise TypeError(f"Expected model as an InteractionProMP, got {type(model).__name__}")
    t, y = check_observations(t_obs, y_obs, model.n_human)
    if grid is None:
        grid = alpha_grid(model, n_alpha, widen)
    loglik, n_observed = grid_log_likelihood(model, t, y, grid.alphas)
    return posterior_from_loglik(grid, loglik, n_observed)


def predict_over_alphas(
    model: InteractionProMP,
    posterior: PhasePosterior,
    weights_at: Callable[[int], WeightPosterior],
    t: FloatArray,
    *,
    average: bool,
    min_weight: float,
    full_cov: bool,
    include_noise: bool,
) -> TrajectoryDistribution:
    """Trajectory prediction at the MAP alpha, or averaged over the alpha posterior.

    Parameters
    ----------
    model : InteractionProMP
    posterior : PhasePosterior
        The task's alpha posterior.
    weights_at : callable
        ``weights_at(i)``: the weight posterior conditioned at grid value i.
    t : array, shape (n_steps,)
        Seconds since onset.
    average : bool
        False: the MAP grid value (the paper's plug-in). True: every grid value with
        probability >= ``min_weight`` (and the MAP one), moment-matched mixture.
    min_weight, full_cov, include_noise :
        See :meth:`phasefilter.tasks.Recognition.predict`.
    """
    if average:
        keep = np.flatnonzero(posterior.prob >= min_weight)
        keep = np.union1d(keep, [posterior.map_index])
    else:
        keep = np.array([posterior.map_index])
    parts = [
        model.predict(t, weights_at(int(i)), full_cov=full_cov, include_noise=include_noise)
        for i in keep
    ]
    if len(parts) == 1:
        return parts[0]
    return TrajectoryDistribution.mixture(parts, posterior.prob[keep])


# --------------------------------------------------------------------------- recursive form
@dataclass(frozen=True, slots=True)
class HypothesisBank:
    """The (task, alpha) hypotheses of a recursive grid filter, stacked (SPEC section 5).

    Hypothesis ``h = k * n_alpha + i`` is task k at grid value i.

    Attributes
    ----------
    alphas : array, shape (n_tasks, n_alpha)
        Each task's grid (:func:`alpha_grid` of its model).
    log_prior : array, shape (n_tasks, n_alpha)
        Each grid's prior log-masses.
    rate : array, shape (n_tasks * n_alpha,)
        Phase rate ``alpha / D_nom`` of each hypothesis (1/s).
    noise_var : array, shape (n_tasks * n_alpha, n_human)
        Observation noise of the hypothesis' task.
    """

    alphas: FloatArray
    log_prior: FloatArray
    rate: FloatArray
    noise_var: FloatArray

    @classmethod
    def from_models(
        cls, models: tuple[InteractionProMP, ...], n_alpha: int, widen: float
    ) -> HypothesisBank:
        """Stack the alpha grids of ``models`` (which must share one basis)."""
        bases = {model.basis for model in models}
        if len(bases) != 1:
            raise ValueError(
                "Expected every task model with the same basis (n_basis, width, outside) to "
                f"stack their hypotheses, got {sorted(map(repr, bases))}"
            )
        grids = [alpha_grid(model, n_alpha, widen) for model in models]
        alphas = np.stack([g.alphas for g in grids])
        durations = np.array([m.duration for m in models])
        noise = np.stack([m.noise_var[: m.n_human] for m in models])
        return cls(
            alphas,
            np.stack([g.log_prior for g in grids]),
            (alphas / durations[:, None]).reshape(-1),
            np.repeat(noise, alphas.shape[1], axis=0),
        )

    @property
    def n_tasks(self) -> int:
        """Number of tasks K."""
        return int(self.alphas.shape[0])

    @property
    def n_alpha(self) -> int:
        """Grid size A per task."""
        return int(self.alphas.shape[1])

    def grid(self, k: int) -> AlphaGrid:
        """The alpha grid of task ``k``."""
        return AlphaGrid(self.alphas[k], self.log_prior[k])


@dataclass(frozen=True, slots=True)
class GridFilterState:
    """Per-hypothesis Gaussian over the human weight blocks and running log-likelihood.

    Attributes
    ----------
    mean : array, shape (n_tasks * n_alpha, n_human * n_basis)
    cov : array, shape (n_tasks * n_alpha, n_human * n_basis, n_human * n_basis)
    loglik : array, shape (n_tasks * n_alpha,)
        ``log p(y_1..j | task, alpha)`` so far (chain rule of the increments).
    n_observed : int
        Scalar components observed so far.
    """

    mean: FloatArray
    cov: FloatArray
    loglik: FloatArray
    n_observed: int = 0


def grid_filter_init(models: tuple[InteractionProMP, ...], bank: HypothesisBank) -> GridFilterState:
    """Every hypothesis starts at its task's human-block prior."""
    n_h = models[0].n_human * models[0].n_basis
    mean = np.repeat(np.stack([m.mean[:n_h] for m in models]), bank.n_alpha, axis=0)
    cov = np.repeat(np.stack([m.cov[:n_h, :n_h] for m in models]), bank.n_alpha, axis=0)
    return GridFilterState(mean, cov, np.zeros(mean.shape[0]), 0)


def grid_filter_update(
    basis: Any,
    bank: HypothesisBank,
    state: GridFilterState,
    t: float,
    y: FloatArray,
    out: tuple[FloatArray, FloatArray] | None = None,
) -> GridFilterState:
    """One sample ``(t, y)`` for all hypotheses at once: a rank-m Kalman update each.

    Parameters
    ----------
    basis : GaussianBasis
        The shared basis of the models.
    bank : HypothesisBank
    state : GridFilterState
    t : float
        Seconds since onset.
    y : array, shape (n_human,)
        NaN marks occluded components; an all-NaN sample returns ``state`` unchanged.
    out : (array, array), optional
        Buffers for the new mean and covariance, see
        :func:`phasefilter._linalg.batched_kalman_update`.

    Returns
    -------
    GridFilterState
    """
    observed = ~np.isnan(y)
    if not observed.any():
        return state
    psi = basis(bank.rate * t)  # (n_hyp, N)
    H = design_matrix(psi[:, None, :], observed[None, :])  # (n_hyp, m, n_h)
    residual = y[observed][None, :] - (H @ state.mean[:, :, None])[:, :, 0]
    n_basis = psi.shape[1]
    # H cov from the observed blocks' rows only: row r of H is psi in block d_r
    HC = np.concatenate(
        [
            psi[:, None, :] @ state.cov[:, d * n_basis : (d + 1) * n_basis, :]
            for d in np.flatnonzero(observed)
        ],
        axis=1,
    )
    mean, cov, increment = batched_kalman_update(
        state.mean, state.cov, H, residual, bank.noise_var[:, observed], out, HC
    )
    return GridFilterState(
        mean, cov, state.loglik + increment, state.n_observed + int(observed.sum())
    )


@dataclass(frozen=True, slots=True)
class BankSummary:
    """Every task's alpha posterior from a bank's running log-likelihoods, vectorised.

    Attributes
    ----------
    log_prob : array, shape (n_tasks, n_alpha)
        Normalised ``log p(alpha_i | y, task k)``.
    log_likelihood : array, shape (n_tasks, n_alpha)
    log_evidence : array, shape (n_tasks,)
    map_index : array of int, shape (n_tasks,)
    """

    log_prob: FloatArray
    log_likelihood: FloatArray
    log_evidence: FloatArray
    map_index: NDArray[np.int64]

    @classmethod
    def from_bank(cls, bank: HypothesisBank, loglik: FloatArray) -> BankSummary:
        """Normalise the joint ``loglik + log_prior`` of each task (log-sum-exp)."""
        loglik = loglik.reshape(bank.n_tasks, bank.n_alpha)
        joint = loglik + bank.log_prior
        top = joint.max(axis=1, keepdims=True)
        evidence = top[:, 0] + np.log(np.exp(joint - top).sum(axis=1))
        return cls(joint - evidence[:, None], loglik, evidence, np.argmax(joint, axis=1))

    def scores(self, rule: str) -> FloatArray:
        """Task scores: the MAP log-likelihood (``"plugin"``) or the evidence."""
        if rule == "plugin":
            return self.log_likelihood[np.arange(self.map_index.size), self.map_index]
        return self.log_evidence

    def posterior(self, bank: HypothesisBank, k: int, n_observed: int) -> PhasePosterior:
        """The :class:`PhasePosterior` of task ``k``."""
        return PhasePosterior(
            bank.alphas[k],
            bank.log_prior[k],
            self.log_likelihood[k],
            self.log_prob[k],
            float(self.log_evidence[k]),
            n_observed,
        )
