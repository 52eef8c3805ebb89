"""Posterior over the temporal scaling alpha on a grid (SPEC section 5; the paper's method).

The grid's nodes and prior masses are built in :mod:`phasefilter.inference.grid.nodes`
(re-exported here); this module holds the likelihood over them, the posterior, and the
checks that a person lies beyond the grid or the demonstrations.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._core.deprecation import renamed_attributes, renamed_function
from phasefilter._core.linalg import (
    design_matrix,
    gaussian_loglik_batched,
    lowrank_loglik_stacked,
)
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_choice, check_observations
from phasefilter.inference.grid.increments import grid_timing_log_likelihood
from phasefilter.inference.grid.nodes import (  # noqa: F401  (re-exported)
    DEFAULT_N_ALPHA,
    DEFAULT_REACH,
    DEFAULT_SPACING,
    DEFAULT_WIDEN,
    MIN_ALPHA_FRACTION,
    SPACINGS,
    TAIL_STEP,
    AlphaGrid,
    alpha_grid,
    alpha_grids,
    tail_points,
)
from phasefilter.model.phase_map import PhaseMap, log_normalize
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel

#: Task-recognition rules of a grid estimate (SPEC section 6).
RULES = ("plugin", "marginal")


@dataclass(frozen=True, slots=True)
class AlphaPosterior:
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
    log_prior_density : array, shape (n_alpha,), optional
        Prior density at the grid points (see :class:`AlphaGrid`); with it, :attr:`mean`,
        :attr:`std` and :meth:`phase_map` describe the continuous posterior between the
        grid points rather than the point masses.
    timing_log_likelihood : array, shape (n_alpha,), optional
        The tempered evidence ``sum_j w_j log p(y_j | y_<j, alpha_k)`` the posterior over
        alpha is made of when the model's residuals are correlated
        (:mod:`phasefilter.model.correlation`); None: ``log_likelihood`` itself.
    """

    alphas: FloatArray
    log_prior: FloatArray
    log_likelihood: FloatArray
    log_prob: FloatArray
    log_evidence: float
    n_observed: int
    log_prior_density: FloatArray | None = None
    timing_log_likelihood: FloatArray | None = None

    @property
    def _timing(self) -> FloatArray:
        t = self.timing_log_likelihood
        return self.log_likelihood if t is None else t

    def phase_map(
        self, duration: float, max_components: int | None = None
    ) -> tuple[PhaseMap, NDArray[np.intp]]:
        """The continuous posterior as a :class:`phasefilter.PhaseMap`, and each component's node.

        Parameters
        ----------
        duration : float
            The model's nominal duration ``D_nom`` (s).
        max_components : int, optional
            Compress the map for predictions (:meth:`PhaseMap.compressed`, never merging
            components of different nodes); default the full refined map.
        """
        if self.log_prior_density is None:
            keep = np.flatnonzero(self.prob > 0)
            p = self.prob[keep]
            pm = PhaseMap(np.zeros(keep.size), self.alphas[keep] / duration, p / p.sum(), duration)
            node = keep
        else:
            pm, node = PhaseMap.from_grid(
                self.alphas, self._timing + self.log_prior_density, duration
            )
        if max_components is not None:
            pm, representative = pm.compressed(max_components, node)
            node = node[representative]
        return pm, node

    def __repr__(self) -> str:
        return (
            f"AlphaPosterior(n_alpha={self.alphas.size}, alpha={self.mean:.4g} ± {self.std:.4g}, "
            f"map_alpha={self.map_alpha:.4g}, n_observed={self.n_observed})"
        )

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
        """``log p(y* | alpha*, theta)``, the paper's plug-in task score.

        ``alpha*`` maximises the untempered ``log p(y* | alpha) + log p(alpha)``, so the
        recognition does not depend on the timing's tempering (the same node as
        :attr:`map_alpha` when there is none).
        """
        joint = self.log_likelihood + self.log_prior
        return float(self.log_likelihood[int(np.argmax(joint))])

    @property
    def prob(self) -> FloatArray:
        """Posterior probabilities, array shape (n_alpha,), summing to one."""
        return np.exp(self.log_prob)

    @property
    def mean(self) -> float:
        """Posterior mean of alpha."""
        return self.phase_map(1.0)[0].alpha()[0]

    @property
    def std(self) -> float:
        """Posterior standard deviation of alpha."""
        return self.phase_map(1.0)[0].alpha()[1]


def grid_log_likelihood(
    model: InteractionModel,
    t: FloatArray,
    y: FloatArray,
    alphas: FloatArray,
) -> tuple[FloatArray, int]:
    """``log p(y* | alpha_k)`` for every grid value at once (no loop over alphas).

    With fewer observed components than human weights the (n_obs, n_obs) innovation
    covariance ``H Sigma_HH H^T + Sigma_y`` is factorised directly; with more, the same
    likelihood is evaluated in weight space (:func:`lowrank_loglik_batched`), whose cost
    grows only linearly with the number of observations. Both are exact.

    Parameters
    ----------
    model : InteractionModel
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
    j_idx, d_idx = np.nonzero(observed)
    rows = psi[:, j_idx, :]  # (A, n_obs, N): row r of H is rows[:, r] in block d_idx[r]
    mean_blocks = model.mean[:n_h].reshape(model.n_human, model.n_basis)
    residual = y[observed][None, :] - np.einsum("arn,rn->ar", rows, mean_blocks[d_idx])
    r_diag = model.noise_var[d_idx]
    if n_obs > n_h:
        # Z = [H L | residual] with the rows grouped by DoF (the likelihood does not depend
        # on their order): each DoF's rows times its block of rows of L, no (A, n_obs, n_h) H
        factor = model.human_cov_factor.reshape(model.n_human, model.n_basis, n_h)
        order = np.argsort(d_idx, kind="stable")
        bounds = np.searchsorted(d_idx[order], np.arange(model.n_human + 1))
        Z = np.empty((alphas.shape[0], n_obs, n_h + 1))
        for d in range(model.n_human):
            a, b = bounds[d], bounds[d + 1]
            if b > a:
                np.matmul(rows[:, order[a:b], :], factor[d], out=Z[:, a:b, :n_h])
        Z[:, :, n_h] = residual[:, order]
        return lowrank_loglik_stacked(Z, r_diag[order]), n_obs
    H = design_matrix(psi, observed)  # (A, n_obs, n_h)
    S = H @ model.cov[:n_h, :n_h] @ H.transpose(0, 2, 1)
    S[:, np.arange(n_obs), np.arange(n_obs)] += r_diag
    return gaussian_loglik_batched(residual, S), n_obs


def posterior_from_loglik(
    grid: AlphaGrid, loglik: FloatArray, n_observed: int, timing: FloatArray | None = None
) -> AlphaPosterior:
    """Combine grid log-likelihoods with the grid's prior masses (log-sum-exp).

    ``timing``: the tempered evidence the alpha posterior is made of (default ``loglik``);
    the task's evidence is always ``loglik``'s.
    """
    joint = loglik + grid.log_prior
    top = float(joint.max())
    evidence = top + float(np.log(np.exp(joint - top).sum()))
    log_prob = joint - evidence if timing is None else log_normalize(timing + grid.log_prior)
    return AlphaPosterior(
        grid.alphas,
        grid.log_prior,
        loglik,
        log_prob,
        evidence,
        n_observed,
        grid.log_prior_density,
        timing,
    )


def alpha_posterior(
    model: InteractionModel,
    t_obs: ArrayLike,
    y_obs: ArrayLike,
    n_alpha: int = DEFAULT_N_ALPHA,
    *,
    widen: float = DEFAULT_WIDEN,
    grid: AlphaGrid | None = None,
) -> AlphaPosterior:
    """Posterior over the temporal scaling given human observations (SPEC section 5).

    Parameters
    ----------
    model : InteractionModel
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
    AlphaPosterior
    """
    if not isinstance(model, InteractionModel):
        raise TypeError(f"Expected model as an InteractionProMP, got {type(model).__name__}")
    t, y = check_observations(t_obs, y_obs, model.n_human)
    if grid is None:
        grid = alpha_grid(model, n_alpha, widen)
    return grid_posteriors((model,), t, y, (grid,))[0]


def grid_posteriors(
    models: tuple[InteractionModel, ...],
    t: FloatArray,
    y: FloatArray,
    grids: tuple[AlphaGrid, ...] | list[AlphaGrid],
) -> list[AlphaPosterior]:
    """Every model's alpha posterior on its grid (checked observations; one stream pass).

    The tempered timing evidence of the models with ``noise_time > 0`` comes from one
    pass over the samples for all of them (:func:`grid_timing_log_likelihood`).
    """
    timings = grid_timing_log_likelihood(models, t, y, [g.alphas for g in grids])
    out = []
    for model, grid, timing in zip(models, grids, timings, strict=True):
        loglik, n_observed = grid_log_likelihood(model, t, y, grid.alphas)
        out.append(posterior_from_loglik(grid, loglik, n_observed, timing))
    return out


#: Mass groups of the continuous alpha posterior used for predictions (cut at node changes
#: too). Against the full refined map (100-800 components) on the toy tasks the predicted
#: mean moved by at most 0.06 % of its std and the std by at most 0.7 % (1.2 % with the
#: wider timing of the coverage-chosen correlation times; tests/model/test_library.py), at
#: 5-25x less cost.
PREDICTION_COMPONENTS = 16


def grid_weight_posterior(
    model: InteractionModel,
    posterior: AlphaPosterior,
    weights_at: Callable[[int], tuple[FloatArray, FloatArray]],
    average: bool,
) -> WeightPosterior:
    """The weight posterior of a grid estimate, at the MAP alpha or over the alpha posterior.

    Parameters
    ----------
    model : InteractionModel
    posterior : AlphaPosterior
        The task's alpha posterior.
    weights_at : callable
        ``weights_at(i)``: mean and covariance of the human weight blocks conditioned at grid
        value i, shapes (n_human * n_basis,) and (n_human * n_basis, n_human * n_basis).
    average : bool
        False: the MAP grid value with its known scaling (the paper's plug-in). True: the
        continuous alpha posterior (:meth:`AlphaPosterior.phase_map`, compressed to
        ``PREDICTION_COMPONENTS`` mass groups per node) as a mixture whose components use
        the weights of their nearest grid value.
    """
    n_obs = posterior.n_observed
    if not average:
        mean_h, cov_h = weights_at(posterior.map_index)
        pm = PhaseMap.constant(posterior.map_alpha, model.duration)
        return model.from_human_posterior(mean_h, cov_h, pm, n_obs)
    pm, node = posterior.phase_map(model.duration, PREDICTION_COMPONENTS)
    nodes, cov_index = np.unique(node, return_inverse=True)
    moments = [weights_at(int(i)) for i in nodes]
    means_h = np.stack([moments[g][0] for g in cov_index])
    covs_h = np.stack([m[1] for m in moments])
    return model.mixture_from_human(pm, means_h, covs_h, cov_index, n_obs)


def rule_scores(rule: str, map_log_likelihood: FloatArray, log_evidence: FloatArray) -> FloatArray:
    """Per-task recognition scores of a grid estimate (SPEC section 6).

    Parameters
    ----------
    rule : {"plugin", "marginal"}
        ``"plugin"``: the log-likelihood at each task's MAP alpha (the paper);
        ``"marginal"``: the evidence, the likelihood averaged over the alpha prior.
    map_log_likelihood, log_evidence : arrays, shape (n_tasks,)

    Returns
    -------
    array, shape (n_tasks,)
    """
    rule = check_choice(rule, "rule", RULES)
    return np.asarray(map_log_likelihood if rule == "plugin" else log_evidence, dtype=np.float64)


#: The former name of :func:`alpha_posterior` (it is a posterior over alpha, not phase).
phase_posterior = renamed_function(alpha_posterior, "phase_posterior")

#: The former name of :class:`AlphaPosterior`, served with a warning.
__getattr__ = renamed_attributes(__name__, {"PhasePosterior": ("AlphaPosterior", AlphaPosterior)})


#: Posterior mass on the first or last alpha grid point above which the grid is too narrow.
EDGE_MASS = 0.5


#: Appended to a "slower" warning by an estimator whose clock starts at the onset (no latent
#: onset): there a rest before the movement reads as a very slow movement.
EARLY_CLOCK_HINT = (
    "; or the clock started before the movement, which this estimator cannot tell from a slow "
    "start: its onset is not latent (the default method='mixture', and 'grid' with its "
    "default onset_step, read a rest before the movement as a rest)"
)


def warn_if_at_grid_edge(
    task: str, posterior: AlphaPosterior, stacklevel: int = 3, slow_hint: str = ""
) -> bool:
    """Warn (UserWarning) when the alpha posterior piles up on the grid's first or last point.

    Then the person is slower (or faster) than the grid covers, e.g. slower than every
    demonstration: the phase is clipped to the grid and its std is too small. ``slow_hint``
    is appended to a "slower" warning (:data:`EARLY_CLOCK_HINT`). Returns whether it warned.
    """
    if posterior.n_observed == 0 or posterior.alphas.size < 2:
        return False
    prob = posterior.prob
    for index, how in ((0, "slower"), (-1, "faster")):
        if prob[index] > EDGE_MASS:
            warnings.warn(
                f"The alpha posterior of {task!r} sits at the edge of its grid "
                f"(alpha = {posterior.alphas[index]:.3g} holds {prob[index]:.0%}): the person "
                f"is {how} than the grid covers; pass reach=2 (tails beyond the demonstrations) "
                "or a larger widen= (or n_alpha=; --reach / --widen / --n-alpha at the command "
                f"line){slow_hint if how == 'slower' else ''}",
                UserWarning,
                stacklevel=stacklevel,
            )
            return True
    return False


#: How far beyond the slowest / fastest demonstration (as a fraction of its alpha) a person
#: must be, with :data:`BEYOND_PROBABILITY` of the estimate's mass, before the speed warning
#: fires.
SPEED_MARGIN = 0.2


def demonstrated_speeds(
    model: InteractionModel, margin: float = SPEED_MARGIN
) -> tuple[float, float]:
    """The alphas a task's demonstrations span, widened by ``margin``: ``(low, high)``.

    From the demonstrations' durations the fit keeps (``model.info["durations"]``,
    ``alpha = D_nom / duration``): ``min / (1 + margin)`` and ``max * (1 + margin)``. A model
    without them (built by hand) falls back to its default alpha grid's span.
    """
    durations = model.info.get("durations")
    if not durations:
        grid = alpha_grid(model)
        return float(grid.alphas[0]), float(grid.alphas[-1])
    alphas = model.duration / np.asarray(durations, dtype=np.float64)
    return float(alphas.min() / (1.0 + margin)), float(alphas.max() * (1.0 + margin))


#: The speed warning fires when the alpha estimate puts this much of its mass beyond the
#: demonstrated speeds (one-sided). It was 2 stds (0.977) until the correlation times were
#: chosen for honest held-out timing: the mixture's alpha for a person 1.5x faster than
#: every demonstration (a 1.2 s reach, 30 samples) then got no further than 1.94 stds past
#: the edge, while one at the demonstrations' median speed came no closer than 0.85 stds.
BEYOND_PROBABILITY = 0.95
#: Its normal quantile (``scipy.special.ndtri(0.95)``; tested), kept as a number so that
#: importing the package does not load scipy.
BEYOND_Z = 1.6448536269514722


def warn_if_beyond_speeds(
    task: str, alpha: Any, low: float, high: float, stacklevel: int = 3, slow_hint: str = ""
) -> bool:
    """Warn (UserWarning) when an alpha estimate lies beyond the demonstrated speeds.

    ``alpha`` (an :class:`~phasefilter.inference.task_posterior.Estimate`) with at least
    :data:`BEYOND_PROBABILITY` of its (Gaussian) mass below ``low`` or above ``high``
    (:func:`demonstrated_speeds`) means the person is slower (or faster) than every
    demonstration, and the timing is extrapolated. Every estimator checks it (the grid also
    has its edge warning). ``slow_hint`` is appended to a "slower" warning. Returns whether
    it warned.
    """
    value, std = float(alpha.value), float(alpha.std)
    z = BEYOND_Z * std
    beyond_low, beyond_high = value + z < low, value - z > high
    for beyond, how, edge in ((beyond_low, "slower", low), (beyond_high, "faster", high)):
        if beyond:
            warnings.warn(
                f"The alpha estimate of {task!r} ({value:.3g} +- {std:.2g}) lies "
                f"beyond the demonstrated speeds (alpha {low:.3g} to {high:.3g}): the person "
                f"is {how} than every demonstration, so the timing is extrapolated (edge "
                f"{edge:.3g}){slow_hint if how == 'slower' else ''}",
                UserWarning,
                stacklevel=stacklevel,
            )
            return True
    return False
