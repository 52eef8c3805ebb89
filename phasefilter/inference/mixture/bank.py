"""Estimator "mixture": a Gaussian sum over speed, onset and motion hypotheses (SPEC 10).

Per task, a set of components, each the Kalman filter's Gaussian over ``x = [z, log zdot,
w_H]`` (:mod:`phasefilter.inference.kalman.bank`), seeded at

- the nodes of the task's alpha grid (:func:`phasefilter.alpha_grid`), ``log zdot =
  log(alpha / D_nom)``, each with the prior mass of its node and, by default, the rate
  variance of its cell (so the components cover the speeds between nodes);
- the onset: latent (:mod:`phasefilter.inference.mixture.onsets`, the grid's change point: a
  waiting component per task hands a slot to each onset the clock passes), or fixed delays
  ``t_0`` (``onsets``, s): the phase starts at ``z = -alpha t_0 / D_nom`` and the bases hold
  the start pose while it is negative;
- two motion models (``motion="both"``): a steady speed (by default exactly constant, the
  grid's; ``steady=`` gives it a fraction of the drifting rate noise) and a drifting rate
  (the Kalman filter's rate noise, for speed changes within a movement).

Each sample updates every component (the Kalman bank's compiled step, iterated where its
linearisation fails and the component carries weight,
:mod:`phasefilter.inference.kalman.iterated`), and a component's log weight gains its predictive
log-likelihood: the weights are the posterior over the hypotheses, a task's evidence the sum
of its components' (a bank of multiple-model filters, as Stone Soup's Gaussian-mixture
trackers). With correlated residuals (the models' ``noise_time``) a component's timing
update and its weight within its task are tempered (:mod:`phasefilter.model.correlation`);
the task evidence keeps the full likelihood, raised to one power for the whole stream
(``temper_tasks``). Robustness: a sample no heavy component of any task explains is
gated (:mod:`phasefilter.inference.robust`); a heavy component that cannot explain a sample
keeps its state (its weight pays the likelihood), so it never diverges; components whose
weight falls ``prune`` nats below their task's best, or whose rate leaves the prior's +-6
std, are dropped (never the best of a task).

Limits the tests check: zero rate noise, no rate spread, one onset, no pruning: the
recursive alpha grid's hypotheses, likelihoods and weights exactly; one component (one
alpha node at the prior's mean with the prior's rate variance): the Kalman filter exactly.

Why this module is long: one estimator with its many documented options (seeds, onsets,
motion models, pruning), its update, and every belief and prediction the protocol asks
of it; the state and the onset slots live in their own modules.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import compiled_group_logsumexp, warm_up, writable
from phasefilter._core.linalg import mixture_robot_mean
from phasefilter._core.map_kernels import (
    compiled_gaussian_sum_moments,
    compiled_task_moments_now,
    warm_up_maps,
)
from phasefilter._core.quadrature import (
    condition_on_nodes,
    gauss_hermite_grid,
    gauss_hermite_points,
    gauss_hermite_weights,
)
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_bool, check_choice, check_int, check_scalar
from phasefilter.inference.grid.onsets import DEFAULT_ALIGNED, DEFAULT_MEAN, OnsetPrior
from phasefilter.inference.grid.posterior import DEFAULT_REACH, DEFAULT_WIDEN, alpha_grids
from phasefilter.inference.grid.slots import coarse_nodes
from phasefilter.inference.kalman.bank import (
    DEFAULT_ONSET_STD,
    N_PHASE_STATES,
    RATE_VARIANCE_CAP,
    _rate_noise,
    log_rate_prior,
    time_update,
    warm_up_time_update,
)
from phasefilter.inference.kalman.iterated import (
    failed_linearisations,
    iterate,
    observation_rows,
)
from phasefilter.inference.mixture.onsets import (
    DEFAULT_STEP,
    SLOT_NODES,
    implied_onsets,
    seed_components,
    spawn,
    waiting_components,
)
from phasefilter.inference.mixture.prune import keep_mask
from phasefilter.inference.mixture.state import MixtureState
from phasefilter.inference.mixture.step import (
    Covariances,
    joined,
    predict_and_update,
    predicted_means,
    predicted_rows,
    warm_up_step,
)
from phasefilter.inference.protocol import DeprecatedPredict, register, stack_human_priors
from phasefilter.inference.robust import DEFAULT_GATE, check_gate, gate_threshold, screen
from phasefilter.inference.timing_forecast import MAP_ORDER, timing_robot_mean, warm_up_timing
from phasefilter.model.correlation import (
    DEFAULT_TEMPER_TASKS,
    task_evidence_time,
    temper_timing,
    timing_weight,
)
from phasefilter.model.phase_map import (
    GaussianTiming,
    PhaseMap,
    gaussian_components,
    log_normalize,
    unchecked_map,
)
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel

MOTIONS = ("both", "constant", "drift")
DEFAULT_N_ALPHA = 9
#: The former default fixed onset delays (s); the default is now the latent onset.
DEFAULT_ONSETS = (0.0, 0.3)
#: Components this many nats below their task's best are dropped (a share below 5e-5
#: each; predictions leave out those below 1e-4 anyway). At 10 instead of 25 the five
#: calibration cases (90 trials, seeds 1 and 11) gave the same coverage, NEES and errors to
#: the printed digits, as did both NuiSI protocols, and the update on the bench trials (3
#: tasks) fell from 0.83-0.94 to 0.64-0.72 ms median (19 components instead of 28).
DEFAULT_PRUNE = 10.0
#: With ``motion="both"``, the steady model's rate noise as a fraction of the drifting
#: model's: 0, exactly constant speed. A quarter (0.25) was tried twice. Before the
#: components' timing updates were tempered it lost the phase on real skeletons (NuiSI, the
#: authors' protocol: error up to 2.4x on 5 of 8 cells). With the tempering it is even there
#: (the 8 cells sum to 767 against 763 cm^2). On the synthetic calibration cases (constant /
#: warped / onset / streaming / beyond the demos; 30 trials each, with the score-chosen
#: correlation times of then) its phase coverage was 0.933 / 0.922 / 0.889 / 0.900 / 0.878
#: against 0.922 / 0.867 / 0.900 / 0.878 / 0.911, honest in as many cases, but its mean
#: phase error was larger in every case (constant speed 0.0088 against 0.0066). With the
#: coverage-chosen correlation times the default is honest on all five (0.941-0.985 on 90
#: trials each); ``steady`` was not measured again.
DEFAULT_STEADY = 0.0
RATE_PRUNE_STDS = 6.0
#: Components lighter than this (relative to the task's best) are left out of predictions.
PREDICTION_FLOOR = 1e-4
_GH_W = gauss_hermite_weights(5)
_GH_GRID = np.array(gauss_hermite_grid(5))
#: Gauss-Hermite nodes per timing axis of each component in a prediction over the timing
#: belief (3 x 3 = 9 per component instead of 25). Measured on a plate-handover trial
#: streamed at 50 Hz (3 tasks): the robot mean over 150 steps moved by at most 0.2 % of its
#: range from a 15 x 15 rule's (5 x 5: 0.00 %, 2 x 2: 0.7 %).
PREDICTION_ORDER = 3
_PREDICTION_W = gauss_hermite_weights(PREDICTION_ORDER)


@register
class MixtureBank(DeprecatedPredict):
    """Gaussian sum over speed, onset and motion hypotheses: ``method="mixture"``.

    Parameters
    ----------
    models : tuple of InteractionModel, sharing one basis
    n_alpha : int
        Speed hypotheses per task (alpha grid nodes).
    widen : float
        Grid widening (:func:`phasefilter.alpha_grid`).
    reach : float
        Tail speed hypotheses out to ``reach`` times slower / faster than every
        demonstration (default 1: none).
    spacing : {"quantile", "log"}
        Layout of the seeds' alpha grid (:func:`phasefilter.alpha_grid`). The mixture keeps
        the quantiles (its calibration and NuiSI rows were measured with them; its
        components move off their seeds with the rate noise and are spread over their
        cells); the grid's default is ``"log"``.
    onsets : sequence of float, optional
        Fixed onset delays after the stream's first sample (s), each equally likely a
        priori, instead of the latent onset. None (default): the latent onset.
    onset_step, onset_mean, aligned : float
        The latent onset's prior (:class:`phasefilter.inference.grid.onsets.OnsetPrior`): lattice
        step (s; 0: the clock starts at the onset), mean delay of a late onset (s) and the
        probability of the onset at ``t = 0``. Not with ``onsets``.
    slot_nodes : int
        Alpha nodes of a slot spawned at a late onset (evenly spread over the grid, each
        with the rate variance of its wider cell); the clock's own onset has every node.
    motion : {"both", "constant", "drift"}
        Constant speed, a drifting rate, or both (a steady and a drifting model, each half
        the prior mass).
    steady : float
        ``motion="both"``: the steady model's rate noise as a fraction of the drifting
        model's (0: exactly constant speed).
    rate_noise : float or "learnt", optional
        ``q`` of the drifting model (1/s), as :class:`phasefilter.inference.KalmanBank`'s.
    onset_std : float
        Phase spread of each component at its onset.
    spread : bool
        Give each component the rate variance of its grid cell (False: exactly its node).
    gate : float, optional
        Tail probability of the outlier gate; 0 or None: none.
    prune : float
        Drop components this many nats below their task's best (inf: never).
    temper : bool
        Temper each component's timing update for correlated residuals, as the Kalman
        filter's (the models' ``noise_time``; the component weights are tempered either way).
    temper_tasks : bool
        Raise each task's evidence to the stream's evidence power, for residuals
        correlated in time (:class:`phasefilter.model.correlation.EvidenceCount`), with
        the library's held-out ``task_time`` (:mod:`phasefilter.training.task_time`; 0: no
        effect). Default :data:`~phasefilter.model.correlation.DEFAULT_TEMPER_TASKS`.
    """

    name: ClassVar[str] = "mixture"
    state_names: ClassVar[tuple[str, ...]] = ("phase", "log_rate")
    option_names: ClassVar[tuple[str, ...]] = (
        "n_alpha",
        "widen",
        "onsets",
        "motion",
        "rate_noise",
        "onset_std",
        "spread",
        "gate",
        "prune",
        "steady",
        "reach",
        "spacing",
        "temper",
        "onset_step",
        "onset_mean",
        "aligned",
        "slot_nodes",
        "temper_tasks",
    )

    def __init__(
        self,
        models: tuple[InteractionModel, ...],
        n_alpha: int = DEFAULT_N_ALPHA,
        widen: float = DEFAULT_WIDEN,
        onsets: tuple[float, ...] | None = None,
        motion: str = "both",
        rate_noise: float | str | None = None,
        onset_std: float = DEFAULT_ONSET_STD,
        spread: bool = True,
        gate: float | None = DEFAULT_GATE,
        prune: float = DEFAULT_PRUNE,
        steady: float = DEFAULT_STEADY,
        reach: float = DEFAULT_REACH,
        spacing: str = "quantile",
        temper: bool = True,
        slot_nodes: int = SLOT_NODES,
        onset_step: float | None = None,
        onset_mean: float = DEFAULT_MEAN,
        aligned: float = DEFAULT_ALIGNED,
        temper_tasks: bool = DEFAULT_TEMPER_TASKS,
    ) -> None:
        self.models = tuple(models)
        self.temper = check_bool(temper, "temper")
        self.temper_tasks = check_bool(temper_tasks, "temper_tasks")
        warm_up()
        warm_up_time_update()
        warm_up_step()
        warm_up_timing()
        warm_up_maps()
        self.basis = self.models[0].basis
        self.gate = check_gate(gate)
        self.prune = np.inf if prune == np.inf else check_scalar(prune, "prune", minimum=0.0)
        self.motion = check_choice(motion, "motion", MOTIONS)
        onset_std = check_scalar(onset_std, "onset_std", minimum=0.0)
        if onsets is not None and onset_step is not None:
            raise ValueError("Expected onsets (fixed delays) or onset_step (latent), not both")
        step = 0.0 if onsets is not None else DEFAULT_STEP if onset_step is None else onset_step
        self.onset_prior = OnsetPrior(step, onset_mean, aligned)
        onsets = np.atleast_1d(np.asarray((0.0,) if onsets is None else onsets, dtype=np.float64))
        if onsets.ndim != 1 or not onsets.size or not np.isfinite(onsets).all() or onsets.min() < 0:
            raise ValueError(f"Expected onsets as delays >= 0 (s), got {onsets.tolist()}")
        self.onset_std = onset_std
        n_alpha = check_int(n_alpha, "n_alpha", minimum=1)
        self.n_alpha = n_alpha  # speed hypotheses per task (before tails)
        mean_h, cov_h, self.noise_var_task, self.duration = stack_human_priors(self.models)
        n_state = N_PHASE_STATES + mean_h.shape[1]
        drift_q = [_rate_noise(m, rate_noise) for m in self.models]
        self._rate_prior = np.array(
            [log_rate_prior(m.alpha_mean, m.alpha_std, m.duration) for m in self.models]
        )
        # the range of plausible log rates per task (pruned beyond)
        self._rate_centre = self._rate_prior[:, 0].copy()
        self._rate_limit = RATE_PRUNE_STDS * np.sqrt(RATE_VARIANCE_CAP * self._rate_prior[:, 1])
        steady = check_scalar(steady, "steady", minimum=0.0)
        # a model's rate noise as a fraction of the drifting q (None: the drifting q itself)
        qs = {"both": (steady, None), "constant": (0.0,), "drift": (None,)}[self.motion]
        grids = alpha_grids(self.models, n_alpha, widen, reach, spacing)
        # a model's rate noise (1/s) per motion model and task
        noise = np.array([[d if q is None else q * d for q in qs] for d in drift_q])
        seeds = seed_components(grids, self.duration, self._rate_prior, noise, spread)
        #: What a latent onset's new slot holds: ``slot_nodes`` of the alpha nodes.
        nodes = coarse_nodes(n_alpha, check_int(slot_nodes, "slot_nodes", minimum=2))
        self._seeds = seed_components(grids, self.duration, self._rate_prior, noise, spread, nodes)
        # the fixed onsets (latent: the clock's own), each delay a copy of the seeds
        n = onsets.size
        task, r0, var_r, q = (np.tile(a, n) for a in dataclasses.astuple(seeds)[:4])
        z0 = -np.exp(r0) * np.repeat(onsets, seeds.task.size)
        logw = np.tile(seeds.log_prior, n) - np.log(n)
        onset = None
        if self.onset_prior.latent:  # the clock's own onset (``aligned``), the waiting ones
            wait = waiting_components(self._rate_prior, self.onset_prior.aligned)
            task, r0, var_r, q = (
                np.concatenate([a, b])
                for a, b in zip((task, r0, var_r, q), dataclasses.astuple(wait)[:4], strict=True)
            )
            z0 = np.concatenate([z0, np.zeros(self.n_tasks)])
            logw = np.concatenate([logw + np.log(self.onset_prior.aligned), wait.log_prior])
            onset = np.where(np.arange(task.size) < seeds.task.size, 0.0, np.inf)
        self._task = task
        mean = np.zeros((task.size, n_state))
        mean[:, 0], mean[:, 1], mean[:, N_PHASE_STATES:] = z0, r0, mean_h[self._task]
        cov = np.zeros((task.size, n_state, n_state))
        cov[:, 0, 0], cov[:, 1, 1] = onset_std**2, var_r
        if onset is not None:
            cov[np.isinf(onset), 0, 0] = 0.0  # a waiting component's phase is exactly 0
        cov[:, N_PHASE_STATES:, N_PHASE_STATES:] = cov_h[self._task]
        #: Each component's residual correlation time (its task's ``noise_time``, s).
        self.noise_time = np.array([m.noise_time for m in self.models])
        #: The task evidence's correlation time (s; 0 with temper_tasks=False: power 1).
        self._task_time = task_evidence_time(self.models, self.temper_tasks)
        timing = logw.copy() if self.noise_time.any() else None
        next_onset = self.onset_prior.step if onset is not None else np.inf
        self._init = MixtureState(
            mean, cov, logw, self._task, q, 0.0, 0, 0, timing, -np.inf, onset, next_onset
        )

    @property
    def n_tasks(self) -> int:
        """Number of tasks K."""
        return len(self.models)

    def __repr__(self) -> str:
        return (
            f"MixtureBank(n_tasks={self.n_tasks}, n_components={self._task.size}, "
            f"motion={self.motion!r})"
        )

    # ------------------------------------------------------------------ state
    def init(self) -> MixtureState:
        """Every hypothesis at its prior."""
        return self._init

    def propagate(self, state: MixtureState, t: float) -> MixtureState:
        """Every component's EKF time update to ``t`` (its own motion model).

        Waiting components stay at rest; onsets the clock passed get their slots.
        """
        if t == state.t:
            return state
        return self._moved(*self._slotted(state, t), t)

    def _slotted(
        self, state: MixtureState, t: float
    ) -> tuple[MixtureState, FloatArray, Covariances]:
        """The slots of the onsets the clock passed up to ``t`` appended, nothing moved yet.

        Returns that state, each component's time step to ``t`` (s): 0 for the waiting
        components (held at rest) and the new slots' (made at ``t``), and the covariances of
        all its components. Where slots were appended those are the old stack and the new
        rows, not copied into one (the returned state keeps the old stack as its ``cov``:
        read the covariances from the third value).
        """
        dt = np.full(state.mean.shape[0], t - state.t)
        if state.onset is None:
            return state, dt, state.cov
        dt[np.isinf(state.onset)] = 0.0
        new = spawn(state, t, self.onset_prior, self._seeds, self.onset_std)
        if new is None:
            return state, dt, state.cov
        slotted = state.with_slots(new, join_cov=False)
        return slotted, np.concatenate([dt, np.zeros(new.task.size)]), (state.cov, new.cov)

    def _rate_cap(self, state: MixtureState) -> FloatArray:
        return RATE_VARIANCE_CAP * self._rate_prior[state.task, 1]

    def _moved(
        self, state: MixtureState, dt: FloatArray, cov: Covariances, t: float
    ) -> MixtureState:
        """``state`` with every component (covariances ``cov``) moved on by its ``dt`` (s)."""
        cap = self._rate_cap(state)
        mean, cov = time_update(state.mean, joined(cov), state.rate_noise, cap, dt)
        return dataclasses.replace(state, mean=mean, cov=cov, t=t)

    def update(self, state: MixtureState, t: float, y: FloatArray) -> MixtureState:
        """Predict to ``t``, gate, update every component, reweight, prune.

        The time update, the Kalman update and the tempering run in one pass per component
        (:mod:`phasefilter.inference.mixture.step`).
        """
        state, dt, covs = self._slotted(state, t)
        observed = ~np.isnan(y)
        if not observed.any():
            if t == state.t and covs is state.cov:  # nothing moved, no slot spawned
                return state
            return self._moved(state, dt, covs, t)
        dofs = np.flatnonzero(observed)
        prior_mean = predicted_means(state.mean, dt)
        rows = observation_rows(self.basis, prior_mean, dofs)
        h, lead, psi = rows
        residual = y[dofs][None, :] - h
        offsets = N_PHASE_STATES + dofs * self.basis.n_basis
        noise = self.noise_var_task[state.task][:, dofs]
        timing = state.timing_weight
        w = None
        if timing is not None:
            w = timing_weight(t - state.t_seen, self.noise_time)[state.task]
        temper = w if self.temper and w is not None else np.ones(dt.size)
        cap = self._rate_cap(state)
        step = predict_and_update(
            self.basis, state.mean, prior_mean, covs, dt, state.rate_noise, cap,
            lead, psi, offsets, residual, noise, temper,
        )  # fmt: skip
        increment = step.loglik
        outlier, ask, d2 = screen(self.gate, step.d2, state.within, state.task, dofs.size)
        if outlier:
            moved = self._moved(state, dt, covs, t)
            return dataclasses.replace(moved, n_outliers=state.n_outliers + 1)
        # where one linearisation was not enough, Gauss-Newton steps (see iterated.py)
        log_weight = state.log_weight + increment
        mean, cov = step.mean, step.cov
        bad = failed_linearisations(
            self.basis,
            prior_mean,
            step.plain_mean,
            y,
            dofs,
            offsets,
            noise,
            rows,
            log_weight,
            step.errors,
        )
        stay = ask[d2 > gate_threshold(dofs.size, self.gate)] if self.gate else ask
        redo = np.union1d(bad, stay) if bad.size or stay.size else bad
        if redo.size:  # the few components whose predicted covariance is needed again
            prior_cov = predicted_rows(state.mean, covs, state.rate_noise, cap, dt, redo)
            if bad.size:
                at = np.searchsorted(redo, bad)
                x, p = iterate(
                    self.basis, prior_mean[bad], prior_cov[at], step.plain_mean[bad],
                    y, dofs, offsets, noise[bad], tuple(r[bad] for r in rows),
                )  # fmt: skip
                temper_timing(prior_mean[bad], prior_cov[at], x, p, temper[bad])
                mean[bad], cov[bad] = x, p
            # a heavy component the sample is an outlier for keeps its state (its weight pays)
            at = np.searchsorted(redo, stay)
            mean[stay], cov[stay] = prior_mean[stay], prior_cov[at]
        if timing is not None:
            timing = timing + w * increment
        new = dataclasses.replace(
            state,
            mean=mean,
            cov=cov,
            t=t,
            log_weight=log_weight,
            n_observed=state.n_observed + int(observed.sum()),
            timing_weight=timing,
            t_seen=t,
            evidence=state.evidence.after(t - state.t_seen, self._task_time),
        )
        return self._pruned(new)

    def _pruned(self, state: MixtureState) -> MixtureState:
        """Drop light or implausible components, never a task's best."""
        if not np.isfinite(self.prune):
            return state
        keep = self._keep(state)
        if keep.all():
            return state
        return state.take(keep)

    def _keep(self, state: MixtureState) -> NDArray[np.bool_]:
        """The components :meth:`_pruned` keeps (:func:`~.prune.keep_mask`)."""
        return keep_mask(state, self.n_tasks, self._rate_centre, self._rate_limit, self.prune)

    # ---------------------------------------------------------------- beliefs
    def log_evidence(self, state: MixtureState) -> FloatArray:
        """``log sum_c pi_c p(y | c)`` of every task."""
        kernel = compiled_group_logsumexp()
        if kernel is not None:
            return kernel(writable(state.log_weight), writable(state.task, np.int64), self.n_tasks)
        out = np.empty(self.n_tasks)
        for k in range(self.n_tasks):
            w = state.log_weight[state.task == k]
            top = w.max()
            out[k] = top + np.log(np.exp(w - top).sum())
        return out

    def task_scores(self, state: MixtureState) -> FloatArray:
        """Each task's evidence (marginal rule); ``temper_tasks``: to the evidence power."""
        scores = self.log_evidence(state)
        return state.evidence.power * scores

    def _members(self, state: MixtureState, k: int, floor: float = 0.0) -> tuple:
        idx = np.flatnonzero(state.task == k)
        w = np.exp(log_normalize(state.within[idx]))
        keep = w >= floor * w.max()
        idx, w = idx[keep], w[keep]
        return idx, w / w.sum()

    def onset_posterior(self, state: MixtureState, k: int) -> tuple[FloatArray, FloatArray]:
        """Task ``k``'s onsets (s, increasing; ``inf``: waiting) and their probabilities.

        A component's onset is :func:`implied_onsets`', its weight that within the task.
        """
        idx, w = self._members(state, k)
        onset = implied_onsets(state, idx)
        onsets, index = np.unique(onset, return_inverse=True)
        return onsets, np.bincount(index, w, minlength=onsets.size)

    def phase_map(self, state: MixtureState, k: int) -> PhaseMap:
        """The mixture of the components' Gaussian timings (one component: its Gaussian).

        Components lighter than :data:`PREDICTION_FLOOR` of the heaviest are left out.
        """
        idx, w = self._members(state, k, PREDICTION_FLOOR)
        duration = self.duration[k]
        if idx.size == 1:
            c = idx[0]
            return PhaseMap.from_gaussian(
                state.t, state.mean[c, :2], state.cov[c, :2, :2], duration
            )
        nodes = gauss_hermite_points(state.mean[idx, :2], state.cov[idx, :2, :2]).reshape(-1, 2)
        rates = np.exp(nodes[:, 1])
        weights = (w[:, None] * _GH_W[None, :]).ravel()
        # of the (finite) state's own nodes: not validated again (a belief builds one per task)
        return unchecked_map(nodes[:, 0] - rates * state.t, rates, weights, float(duration))

    def timing_moments(
        self, state: MixtureState, k: int, t: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, float]:
        """Task ``k``'s phase mean and std at times ``t`` (clipped) and alpha mean and std.

        The numbers of :meth:`phase_map`'s ``phase(t)`` and ``alpha()``, in one compiled
        pass over the components when numba is there (a belief's phase and alpha at every
        sample; the map itself is built only when asked for).
        """
        idx, w = self._members(state, k, PREDICTION_FLOOR)
        if idx.size == 1:  # a lone Gaussian: the map's exact moments, without the map
            c = idx[0]
            timing = GaussianTiming(float(state.t), state.mean[c, :2], state.cov[c, :2, :2])
            mean, std = timing.phase(np.atleast_1d(np.asarray(t, dtype=np.float64)))
            rate, rate_std = timing.rate_moments()
            duration = float(self.duration[k])
            return mean, std, rate * duration, rate_std * duration
        kernel = compiled_gaussian_sum_moments()
        if kernel is None:
            pm = self.phase_map(state, k)
            mean, std = pm.phase(t)
            return (mean, std, *pm.alpha())
        mean, std, alpha, alpha_std = kernel(
            w,
            state.mean[idx, :2],
            state.cov[idx, :2, :2],
            _GH_GRID,
            _GH_W,
            float(state.t),
            np.ascontiguousarray(t, dtype=np.float64),
            float(self.duration[k]),
        )
        return mean, std, float(alpha), float(alpha_std)

    def timing_moments_now(self, state: MixtureState) -> list[tuple | None]:
        """Every task's :meth:`timing_moments` at the state's own time, in one compiled pass.

        A task's entry is None where :meth:`timing_moments` must answer (numba missing: every
        task). Equal to :meth:`timing_moments` to rounding (tested).
        """
        kernel = compiled_task_moments_now()
        if kernel is None:
            return [None] * self.n_tasks
        out = np.empty((self.n_tasks, 4))
        count = np.empty(self.n_tasks, np.int64)
        kernel(
            writable(state.within),
            writable(state.task, np.int64),
            self.n_tasks,
            PREDICTION_FLOOR,
            np.ascontiguousarray(state.mean[:, :2]),
            np.ascontiguousarray(state.cov[:, :2, :2]),
            _GH_GRID,
            _GH_W,
            float(state.t),
            writable(self.duration),
            out,
            count,
        )
        return [
            (out[k, :1], out[k, 1:2], float(out[k, 2]), float(out[k, 3])) if count[k] > 0 else None
            for k in range(self.n_tasks)
        ]

    def _components(
        self,
        state: MixtureState,
        k: int,
        average: bool,
        robot: bool = False,
    ) -> tuple[PhaseMap, FloatArray, FloatArray | None, NDArray[np.intp] | None]:
        """Phase map, weight means per map component, covariances and their index.

        ``robot``: the means of the robot weights, not the human ones, and no covariances
        (None), for a robot mean (conditioned on the nodes directly:
        :meth:`InteractionModel.robot_given_human_and_cross`).

        ``average``: each member's ``PREDICTION_ORDER``-squared Gauss-Hermite timing nodes
        with its weights conditioned on each (all members at once; a lone member keeps the
        5 x 5 map of :meth:`PhaseMap.from_gaussian`, exact timing moments included);
        otherwise the heaviest member at its mean timing, with its marginal weights.
        """
        idx, w = self._members(state, k, PREDICTION_FLOOR if average else 0.0)
        duration = self.duration[k]
        mean_w, cross = state.mean[idx, 2:], state.cov[idx, :2, 2:]
        if robot:
            mean_w, cross = self.models[k].robot_given_human_and_cross(mean_w, cross)
        if not average or idx.size == 1:
            c = int(np.argmax(w))
            pm, means, cov = gaussian_components(
                state.t,
                state.mean[idx[c], :2],
                state.cov[idx[c], :2, :2],
                mean_w[c],
                None if robot else state.cov[idx[c], 2:, 2:],
                cross[c],
                duration,
                average,
            )
            return pm, means, None if cov is None else cov[None], None
        timing_mean, timing_cov = state.mean[idx, :2], state.cov[idx, :2, :2]
        nodes = gauss_hermite_points(timing_mean, timing_cov, PREDICTION_ORDER)  # (C, n, 2)
        means, covs = condition_on_nodes(
            mean_w,
            None if robot else state.cov[idx, 2:, 2:],
            timing_mean,
            timing_cov,
            cross,
            nodes,
        )
        rates = np.exp(nodes[..., 1])
        # of the (finite) state's own nodes: not validated again
        pm = unchecked_map(
            (nodes[..., 0] - rates * state.t).ravel(),
            rates.ravel(),
            (w[:, None] * _PREDICTION_W[None, :]).ravel(),
            float(duration),
        )
        index = np.repeat(np.arange(idx.size), _PREDICTION_W.size)
        return pm, means.reshape(-1, means.shape[-1]), covs, index

    def weight_posterior(
        self, state: MixtureState, k: int, average: bool = True, components: bool = True
    ) -> WeightPosterior:
        """The mixture over the components (their timing nodes), or the best one's."""
        pm, means_h, covs, index = self._components(state, k, average)
        return self.models[k].mixture_from_human(
            pm, means_h, covs, index, state.n_observed, components
        )

    def robot_mean(
        self, state: MixtureState, k: int, t: FloatArray, average: bool = True
    ) -> FloatArray:
        """Robot mean trajectory without forming covariances, shape (n_t, n_robot).

        Over the timing belief in one compiled pass (:func:`timing_robot_mean`; the same
        nodes as :meth:`_components`).
        """
        model = self.models[k]
        if average:
            idx, w = self._members(state, k, PREDICTION_FLOOR)
            mean_r, cross_r = model.robot_given_human_and_cross(
                state.mean[idx, 2:], state.cov[idx, :2, 2:]
            )
            order = PREDICTION_ORDER if idx.size > 1 else MAP_ORDER
            timing = state.mean[idx, :2], state.cov[idx, :2, :2]
            return timing_robot_mean(w, *timing, mean_r, cross_r, state.t, t, self.basis, order)
        pm, means_r, _, _ = self._components(state, k, average, robot=True)
        blocks = means_r.reshape(-1, model.n_robot, model.n_basis)
        return mixture_robot_mean(pm.weights, self.basis, pm.component_phases(t), blocks)

    def moments(self, state: MixtureState) -> tuple[FloatArray, FloatArray]:
        """Per task the moment-matched Gaussian over ``[z, log zdot, w_H]``."""
        n = state.mean.shape[1]
        mean, cov = np.zeros((self.n_tasks, n)), np.zeros((self.n_tasks, n, n))
        for k in range(self.n_tasks):
            idx, w = self._members(state, k)
            m = state.mean[idx]
            mean[k] = w @ m
            dev = m - mean[k]
            cov[k] = np.einsum("c,cij->ij", w, state.cov[idx]) + (w[:, None] * dev).T @ dev
        return mean, cov
