"""The recursive alpha grid: one Gaussian per (task, alpha) hypothesis (SPEC section 5).

Each arriving sample is one Kalman update of every hypothesis' human-weight Gaussian with
that sample's rows of H, and the update's predictive log-likelihood is added to the
hypothesis' running total; by the chain rule this equals the batch
:func:`phasefilter.phase_posterior` after every sample. All hypotheses are updated as one
batch. The robot blocks are recovered on demand from the prior cross-covariance.

The timing belief of a task is its alpha posterior made continuous between the grid nodes
(:meth:`phasefilter.PhaseMap.from_grid`), so reported stds do not collapse to zero when the
posterior is narrower than the grid spacing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from phasefilter import _repr
from phasefilter._kernels import warm_up
from phasefilter._linalg import mixture_robot_mean
from phasefilter._validation import check_choice
from phasefilter.inference.alpha_grid import (
    DEFAULT_N_ALPHA,
    DEFAULT_REACH,
    DEFAULT_WIDEN,
    PREDICTION_COMPONENTS,
    RULES,
    AlphaPosterior,
    alpha_grids,
    grid_weight_posterior,
    rule_scores,
)
from phasefilter.inference.increments import grid_step
from phasefilter.inference.protocol import register, stack_human_priors
from phasefilter.inference.robust import DEFAULT_GATE, check_gate, screen
from phasefilter.model.correlation import timing_weight
from phasefilter.model.phase_map import PhaseMap, log_normalize
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionProMP

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GridFilterState:
    """Per-hypothesis Gaussian over the human weight blocks and running log-likelihood.

    Hypothesis ``h = k * n_alpha + i`` is task k at grid value i.

    Attributes
    ----------
    mean : array, shape (n_tasks * n_alpha, n_human * n_basis)
    cov : array, shape (n_tasks * n_alpha, n_human * n_basis, n_human * n_basis)
    loglik : array, shape (n_tasks * n_alpha,)
        ``log p(y_1..j | task, alpha)`` so far (chain rule of the increments).
    n_observed : int
        Scalar components observed so far.
    t : float
        Time of the latest sample (s since onset).
    n_outliers : int
        Samples the outlier gate kept out (:mod:`phasefilter.inference.robust`).
    timing : array, shape (n_tasks * n_alpha,), optional
        The tempered evidence ``sum_j w_j log p(y_j | y_<j, task, alpha)`` that the alpha
        posterior is made of (:mod:`phasefilter.model.correlation`); None: ``loglik``.
    t_seen : float
        Time of the latest sample with an observed component (``-inf``: none yet).
    """

    mean: FloatArray
    cov: FloatArray
    loglik: FloatArray
    n_observed: int = 0
    t: float = 0.0
    n_outliers: int = 0
    timing: FloatArray | None = None
    t_seen: float = -np.inf

    def __repr__(self) -> str:
        return _repr.state(self, "n_hypotheses")

    @property
    def within(self) -> FloatArray:
        """The evidence that ranks the alpha hypotheses within their task."""
        return self.loglik if self.timing is None else self.timing


@register
class GridBank:
    """The paper's alpha grid, recursive: ``OnlineFilter(library, method="grid")``.

    Parameters
    ----------
    models : tuple of InteractionProMP, sharing one basis
    n_alpha : int
        Grid size per task (see :func:`phasefilter.alpha_grid`).
    widen : float
        Grid widening.
    reach : float
        Tail points out to ``reach`` times slower / faster than every demonstration
        (:func:`phasefilter.alpha_grid`; default 1: none).
    rule : {"plugin", "marginal"}
        Task-recognition rule: the likelihood at each task's MAP alpha (the paper) or the
        evidence.
    gate : float, optional
        Tail probability of the outlier gate (:mod:`phasefilter.inference.robust`); 0 or
        None: no gate. A gated sample leaves the state as it was.

    Attributes
    ----------
    alphas : array, shape (n_tasks, n_alpha)
        Each task's grid.
    log_prior : array, shape (n_tasks, n_alpha)
        The grids' prior log-masses.
    log_prior_density : array, shape (n_tasks, n_alpha)
        The alpha prior densities at the grid values.
    rate : array, shape (n_tasks * n_alpha,)
        Phase rate ``alpha / D_nom`` of each hypothesis (1/s).
    """

    name: ClassVar[str] = "grid"
    state_names: ClassVar[tuple[str, ...]] = ("alpha",)
    option_names: ClassVar[tuple[str, ...]] = ("n_alpha", "widen", "rule", "gate", "reach")

    def __init__(
        self,
        models: tuple[InteractionProMP, ...],
        n_alpha: int = DEFAULT_N_ALPHA,
        widen: float = DEFAULT_WIDEN,
        rule: str = "plugin",
        gate: float | None = DEFAULT_GATE,
        reach: float = DEFAULT_REACH,
    ) -> None:
        self.models = tuple(models)
        self._maps: dict[int, tuple[GridFilterState, Any]] = {}  # see _full_map
        self.gate = check_gate(gate)
        warm_up()  # load the compiled kernel now, not on the first sample
        self.rule = check_choice(rule, "rule", RULES)
        self.basis = self.models[0].basis
        grids = alpha_grids(self.models, n_alpha, widen, reach)
        self.alphas = np.stack([g.alphas for g in grids])
        self.log_prior = np.stack([g.log_prior for g in grids])
        self.log_prior_density = np.stack([g.log_prior_density for g in grids])
        self._mean0, self._cov0, noise, durations = stack_human_priors(self.models)
        self.rate = (self.alphas / durations[:, None]).reshape(-1)
        self._task = np.repeat(np.arange(len(self.models)), self.alphas.shape[1])
        self.noise_var = np.repeat(noise, self.n_alpha, axis=0)
        #: Each hypothesis' residual correlation time (its task's ``noise_time``, s).
        self.noise_time = np.repeat([m.noise_time for m in self.models], self.n_alpha)

    @property
    def n_tasks(self) -> int:
        """Number of tasks K."""
        return int(self.alphas.shape[0])

    @property
    def n_alpha(self) -> int:
        """Grid size A per task."""
        return int(self.alphas.shape[1])

    def __repr__(self) -> str:
        return f"GridBank(n_tasks={self.n_tasks}, n_alpha={self.n_alpha}, rule={self.rule!r})"

    # ------------------------------------------------------------------ state
    def init(self) -> GridFilterState:
        """Every hypothesis at its task's human-block prior."""
        mean = np.repeat(self._mean0, self.n_alpha, axis=0)
        cov = np.repeat(self._cov0, self.n_alpha, axis=0)
        timing = np.zeros(mean.shape[0]) if self.noise_time.any() else None
        return GridFilterState(mean, cov, np.zeros(mean.shape[0]), 0, 0.0, 0, timing)

    def predict(self, state: GridFilterState, t: float) -> GridFilterState:
        """The weights are constant in time: only the state's time moves."""
        if t == state.t:
            return state
        return dataclasses.replace(state, t=t)

    def update(
        self,
        state: GridFilterState,
        t: float,
        y: FloatArray,
    ) -> GridFilterState:
        """One sample for all hypotheses at once: a rank-m Kalman update each.

        Parameters
        ----------
        state : GridFilterState
        t : float
            Seconds since onset.
        y : array, shape (n_human,)
            NaN marks occluded components; an all-NaN sample only moves the time.
        """
        observed = ~np.isnan(y)
        if not observed.any():
            return self.predict(state, t)
        # the update computes every hypothesis' innovation distance; the gate reads it
        # (the update is thrown away for an outlier)
        d2 = np.empty(self.rate.shape[0])
        mean, cov, increment = grid_step(
            self.basis, self.rate, state.mean, state.cov, self.noise_var, t, y, d2
        )
        joint = state.within + self.log_prior.reshape(-1)  # the heaviest hypotheses judge
        if screen(self.gate, d2, joint, self._task, int(observed.sum()))[0]:
            return dataclasses.replace(state, t=t, n_outliers=state.n_outliers + 1)
        timing = state.timing
        if timing is not None:
            timing = timing + timing_weight(t - state.t_seen, self.noise_time) * increment
        return GridFilterState(
            mean,
            cov,
            state.loglik + increment,
            state.n_observed + int(observed.sum()),
            t,
            state.n_outliers,
            timing,
            t,
        )

    # ---------------------------------------------------------------- beliefs
    def _joint(self, state: GridFilterState) -> FloatArray:
        return state.loglik.reshape(self.n_tasks, self.n_alpha) + self.log_prior

    def log_evidence(self, state: GridFilterState) -> FloatArray:
        """``log sum_i p(y | alpha_i, k) p(alpha_i)`` of every task."""
        joint = self._joint(state)
        top = joint.max(axis=1)
        return top + np.log(np.exp(joint - top[:, None]).sum(axis=1))

    def task_scores(self, state: GridFilterState) -> FloatArray:
        """Scores by the estimator's rule (:func:`phasefilter.inference.alpha_grid.rule_scores`)."""
        loglik = state.loglik.reshape(self.n_tasks, self.n_alpha)
        best = np.argmax(self._joint(state), axis=1)
        return rule_scores(
            self.rule, loglik[np.arange(self.n_tasks), best], self.log_evidence(state)
        )

    def alpha_posterior(self, state: GridFilterState, k: int) -> AlphaPosterior:
        """The alpha posterior of task ``k`` (equal to the batch :func:`phase_posterior`)."""
        loglik = state.loglik.reshape(self.n_tasks, self.n_alpha)[k]
        joint = loglik + self.log_prior[k]
        log_prob = log_normalize(joint)
        evidence = float(joint[0] - log_prob[0])
        timing = None
        if state.timing is not None:
            timing = state.timing.reshape(self.n_tasks, self.n_alpha)[k]
            log_prob = log_normalize(timing + self.log_prior[k])
        return AlphaPosterior(
            self.alphas[k],
            self.log_prior[k],
            loglik,
            log_prob,
            evidence,
            state.n_observed,
            self.log_prior_density[k],
            timing,
        )

    def phase_map(self, state: GridFilterState, k: int) -> PhaseMap:
        """The continuous alpha posterior of task ``k`` as a phase map."""
        return self._full_map(state, k)[0]

    def _full_map(self, state: GridFilterState, k: int) -> tuple[PhaseMap, NDArray[np.intp]]:
        """Task ``k``'s refined phase map and its components' nodes, built once per state.

        The belief's timing, the edge check and the robot prediction after one sample all
        need it; states are immutable, so the latest state's map is kept per task.
        """
        memo = self._maps.get(k)
        if memo is not None and memo[0] is state:
            return memo[1]
        value = self.alpha_posterior(state, k).phase_map(self.models[k].duration)
        self._maps[k] = (state, value)
        return value

    def _hypothesis(self, state: GridFilterState, k: int, i: int) -> tuple[FloatArray, FloatArray]:
        h = k * self.n_alpha + i
        return state.mean[h], state.cov[h]

    def weight_posterior(
        self, state: GridFilterState, k: int, average: bool = True
    ) -> WeightPosterior:
        """Mixture over the continuous alpha posterior, or the MAP alpha's Gaussian."""
        return grid_weight_posterior(
            self.models[k],
            self.alpha_posterior(state, k),
            lambda i: self._hypothesis(state, k, i),
            average,
        )

    def robot_mean(
        self, state: GridFilterState, k: int, t: FloatArray, average: bool = True
    ) -> FloatArray:
        """Robot mean trajectory without forming covariances, shape (n_t, n_robot)."""
        model = self.models[k]
        if average:
            full, nodes = self._full_map(state, k)
            pm, representative = full.compressed(PREDICTION_COMPONENTS, nodes)
            node = nodes[representative]
        else:
            post = self.alpha_posterior(state, k)
            pm, node = PhaseMap.constant(post.map_alpha, model.duration), [post.map_index]
        mean_r = model.robot_mean_given_human(state.mean[k * self.n_alpha + np.asarray(node)])
        psi = self.basis(pm.component_phases(t))  # (C, n_t, N)
        blocks = mean_r.reshape(len(pm.weights), model.n_robot, model.n_basis)
        return mixture_robot_mean(pm.weights, psi, blocks)

    def moments(self, state: GridFilterState) -> tuple[FloatArray, FloatArray]:
        """Per task the moment-matched Gaussian over ``(alpha, w_H)`` of its hypotheses."""
        K, A = self.n_tasks, self.n_alpha
        joint = state.within.reshape(K, A) + self.log_prior
        p = np.exp(log_normalize(joint, axis=1))  # (K, A): the alpha posterior of each task
        x = np.concatenate([self.alphas[:, :, None], state.mean.reshape(K, A, -1)], axis=2)
        mean = np.einsum("ka,kan->kn", p, x)
        dev = x - mean[:, None, :]
        cov = np.einsum("ka,kan,kam->knm", p, dev, dev)
        cov[:, 1:, 1:] += np.einsum(
            "ka,kanm->knm", p, state.cov.reshape(K, A, *state.cov.shape[1:])
        )
        return mean, cov
