"""The recursive alpha grid: one Gaussian per (task, onset, alpha) hypothesis (SPEC section 5).

Each arriving sample is one Kalman update of every hypothesis' human-weight Gaussian with
that sample's rows of H, and the update's predictive log-likelihood is added to the
hypothesis' running total; by the chain rule this equals the batch
:func:`phasefilter.alpha_posterior` after every sample when the clock starts at the onset
(``onset_step=0``). All hypotheses are updated as one batch. The robot blocks are recovered
on demand from the prior cross-covariance.

By default the onset is latent (``onset_step=0.1``, :mod:`phasefilter.inference.grid.onsets`):
a stream may start with the person at rest, and per task a waiting hypothesis hands its
mass to slots of alpha hypotheses as the clock passes each possible onset. Late slots start
with a few alpha nodes and are made full, exactly, when the data turn to them
(:mod:`phasefilter.inference.grid.slots`).

The timing belief of a task is its alpha posterior made continuous between the grid nodes
(:meth:`phasefilter.PhaseMap.from_grid`), per onset slot, so reported stds do not collapse
to zero when the posterior is narrower than the grid spacing.

The state is :mod:`~phasefilter.inference.grid.state`, the timing belief read as a phase map
:mod:`~phasefilter.inference.grid.maps`, the onset bookkeeping
:mod:`~phasefilter.inference.grid.onsets` and :mod:`~phasefilter.inference.grid.slots`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.kernels import warm_up
from phasefilter._core.linalg import mixture_robot_mean
from phasefilter._core.map_kernels import (
    warm_up_maps,
)
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_bool, check_choice, check_int
from phasefilter.inference.grid.increments import grid_step
from phasefilter.inference.grid.maps import GridMaps, logsumexp
from phasefilter.inference.grid.onsets import (
    DEFAULT_ALIGNED,
    DEFAULT_MEAN,
    DEFAULT_PRUNE,
    DEFAULT_STEP,
    GridHypotheses,
    OnsetPrior,
    concatenate,
    initial_hypotheses,
    marginal_over_onsets,
    spawn_rows,
    surviving_rows,
)
from phasefilter.inference.grid.posterior import (
    DEFAULT_N_ALPHA,
    DEFAULT_REACH,
    DEFAULT_SPACING,
    DEFAULT_WIDEN,
    RULES,
    AlphaPosterior,
    alpha_grids,
    rule_scores,
)
from phasefilter.inference.grid.slots import (
    SLOT_NODES,
    Seed,
    SlotReplay,
    coarse_log_prior,
    coarse_nodes,
    replay,
    slots_to_refine,
)
from phasefilter.inference.grid.state import GridFilterState, _Plan
from phasefilter.inference.protocol import DeprecatedPredict, register, stack_human_priors
from phasefilter.inference.robust import DEFAULT_GATE, check_gate, screen
from phasefilter.model.correlation import (
    DEFAULT_TEMPER_TASKS,
    task_evidence_time,
    timing_weight,
)
from phasefilter.model.phase_map import (
    log_normalize,
)
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel


@register
class GridBank(GridMaps, DeprecatedPredict):
    """The paper's alpha grid, recursive, onset latent: ``OnlineFilter(library, "grid")``.

    Parameters
    ----------
    models : tuple of InteractionModel, sharing one basis
    n_alpha : int
        Grid size per task (see :func:`phasefilter.alpha_grid`).
    widen : float
        Grid widening.
    reach : float
        Tail points out to ``reach`` times slower / faster than every demonstration
        (:func:`phasefilter.alpha_grid`; default 1: none).
    spacing : {"log", "quantile"}
        The grid's layout (:func:`phasefilter.alpha_grid`): evenly spaced in log alpha (the
        default) or the paper's quantiles of the widened prior.
    rule : {"plugin", "marginal"}
        Task-recognition rule: the likelihood at each task's MAP hypothesis (the paper) or
        the evidence.
    gate : float, optional
        Tail probability of the outlier gate (:mod:`phasefilter.inference.robust`); 0 or
        None: no gate. A gated sample leaves the state as it was.
    onset_step : float
        Lattice step (s) of the latent onset (:mod:`phasefilter.inference.grid.onsets`; the
        default 0.1 s is ``DEFAULT_STEP`` there), for a stream that may start with the
        person at rest. 0: the clock starts at the movement's onset (the paper's grid,
        equal to the batch :func:`phasefilter.alpha_posterior`, and about half the work per
        sample). On a clock started early the onset-free grid is confidently wrong
        (``experiments.latent_onset``: 5 % of phases within 2 stds, against 88 %).
    onset_mean : float
        Mean delay (s) of an onset after the clock's start, when it is not at the start.
    aligned : float
        Prior probability that the clock starts at the onset (1: no latent onset).
    prune : float
        Onset slots this many nats below their task's best are dropped (``inf``: never).
    slot_nodes : int
        Alpha nodes of a late onset slot until the data turn to it; it then becomes the
        full grid, exactly (:mod:`phasefilter.inference.grid.slots`). ``n_alpha`` or
        more: every slot full from its onset.
    temper_tasks : bool
        Raise each task's evidence to the stream's evidence power, for residuals
        correlated in time (:class:`phasefilter.model.correlation.EvidenceCount`), with
        the library's held-out ``task_time`` (:mod:`phasefilter.training.task_time`; 0: no
        effect). Default :data:`~phasefilter.model.correlation.DEFAULT_TEMPER_TASKS`.

    Attributes
    ----------
    alphas : array, shape (n_tasks, n_alpha)
        Each task's grid.
    log_prior : array, shape (n_tasks, n_alpha)
        The grids' prior log-masses.
    log_prior_density : array, shape (n_tasks, n_alpha)
        The alpha prior densities at the grid values.
    rate : array, shape (n_tasks * n_alpha,)
        Phase rate ``alpha / D_nom`` of each grid node (1/s).
    onset_prior : OnsetPrior
    """

    name: ClassVar[str] = "grid"
    state_names: ClassVar[tuple[str, ...]] = ("alpha",)
    option_names: ClassVar[tuple[str, ...]] = (
        "n_alpha",
        "widen",
        "rule",
        "gate",
        "reach",
        "onset_step",
        "onset_mean",
        "aligned",
        "prune",
        "spacing",
        "slot_nodes",
        "temper_tasks",
    )

    def __init__(
        self,
        models: tuple[InteractionModel, ...],
        n_alpha: int = DEFAULT_N_ALPHA,
        widen: float = DEFAULT_WIDEN,
        rule: str = "plugin",
        gate: float | None = DEFAULT_GATE,
        reach: float = DEFAULT_REACH,
        onset_step: float = DEFAULT_STEP,
        onset_mean: float = DEFAULT_MEAN,
        aligned: float = DEFAULT_ALIGNED,
        prune: float = DEFAULT_PRUNE,
        spacing: str = DEFAULT_SPACING,
        slot_nodes: int = SLOT_NODES,
        temper_tasks: bool = DEFAULT_TEMPER_TASKS,
    ) -> None:
        self.models = tuple(models)
        self.temper_tasks = check_bool(temper_tasks, "temper_tasks")
        self._maps: dict[int, tuple[GridFilterState, Any]] = {}  # see _full_map
        self._task_rows: tuple[GridHypotheses, list[NDArray[np.intp]]] | None = None
        self.gate = check_gate(gate)
        self.onset_prior = OnsetPrior(onset_step, onset_mean, aligned, prune)
        warm_up()  # load the compiled kernels now, not on the first sample or command
        warm_up_maps()
        self.rule = check_choice(rule, "rule", RULES)
        self.basis = self.models[0].basis
        grids = alpha_grids(self.models, n_alpha, widen, reach, spacing)
        self.alphas = np.stack([g.alphas for g in grids])
        self.log_prior = np.stack([g.log_prior for g in grids])
        self.log_prior_density = np.stack([g.log_prior_density for g in grids])
        self._mean0, self._cov0, self._noise, self.durations = stack_human_priors(self.models)
        self._rates = self.alphas / self.durations[:, None]
        self.rate = self._rates.reshape(-1)
        #: Each task's residual correlation time (its model's ``noise_time``, s).
        self._noise_time = np.array([m.noise_time for m in self.models])
        #: The task evidence's correlation time (s; 0 with temper_tasks=False: power 1).
        self._task_time = task_evidence_time(self.models, self.temper_tasks)
        #: The alpha nodes (and their prior log masses) of a coarse onset slot.
        self._nodes = coarse_nodes(self.n_alpha, check_int(slot_nodes, "slot_nodes", minimum=2))
        self._nodes_log_prior = coarse_log_prior(self.log_prior, self._nodes)
        self._coarse = self.onset_prior.latent and self._nodes.size < self.n_alpha
        p = np.exp(self.log_prior)
        #: Each task's alpha prior mean and variance over its grid (the waiting hypotheses').
        self._alpha_prior = np.stack(
            [(p * self.alphas).sum(1), (p * self.alphas**2).sum(1) - (p * self.alphas).sum(1) ** 2],
            axis=1,
        )

    @property
    def n_tasks(self) -> int:
        """Number of tasks K."""
        return int(self.alphas.shape[0])

    @property
    def n_alpha(self) -> int:
        """Grid size A per task."""
        return int(self.alphas.shape[1])

    def __repr__(self) -> str:
        onset = f", onset_step={self.onset_prior.step:.4g}" if self.onset_prior.latent else ""
        return (
            f"GridBank(n_tasks={self.n_tasks}, n_alpha={self.n_alpha}, rule={self.rule!r}{onset})"
        )

    # ------------------------------------------------------------------ state
    def init(self) -> GridFilterState:
        """Per task its onset-0 slot at the human-block prior (and its waiting hypothesis)."""
        hyp = initial_hypotheses(self._rates, self.log_prior, self.onset_prior)
        mean, cov = self._mean0[hyp.task], self._cov0[hyp.task]
        timing = np.zeros(hyp.size) if self._noise_time.any() else None
        next_onset = self.onset_prior.step if self.onset_prior.latent else np.inf
        replay = SlotReplay() if self._coarse else None
        return GridFilterState(
            mean, cov, np.zeros(hyp.size), 0, 0.0, 0, timing, -np.inf, hyp, next_onset, replay
        )

    def propagate(self, state: GridFilterState, t: float) -> GridFilterState:
        """The weights are constant in time: the time moves, and onsets passed get slots.

        What the last sample decided is carried out first: slots and waiting hypotheses
        it ruled out are dropped (:func:`~phasefilter.inference.grid.onsets.surviving_rows`),
        coarse slots it turned to are refined
        (:mod:`phasefilter.inference.grid.slots`).
        """
        plan = self._plan(state, t)
        if plan.rows is None:
            return state if t == state.t else dataclasses.replace(state, t=t)
        parts = [(state.mean, state.cov, state.loglik, state.timing)]
        parts[0] = tuple(None if x is None else x[plan.rows] for x in parts[0])
        if plan.refined:
            parts.append(self._replayed(plan.refined, state.replay))
        timing = None if state.timing is None else np.concatenate([p[3] for p in parts])
        return dataclasses.replace(
            state,
            mean=np.concatenate([p[0] for p in parts]),
            cov=np.concatenate([p[1] for p in parts]),
            loglik=np.concatenate([p[2] for p in parts]),
            timing=timing,
            t=t,
            hypotheses=plan.hypotheses,
            next_onset=plan.next_onset,
            replay=plan.replay,
            settled=True,
        )

    def _plan(self, state: GridFilterState, t: float) -> _Plan:
        """What the state becomes at ``t``, from what its evidence decided (see :class:`_Plan`).

        Drops the slots the evidence ruled out, takes the coarse slots it turned to out of
        the main rows (they are replayed full and go last), then spawns the slots of the
        onsets the clock passed (coarse ones keep their seed). The update gathers the
        main rows as it reads the covariances, so none of this copies the (B, n, n) stack.
        """
        hyp, next_onset, slots = state.hypotheses, state.next_onset, state.replay
        joint = state.within + hyp.log_mass
        rows = None
        decide = self.onset_prior.latent and not state.settled  # a task is one slot otherwise
        if decide:
            rows = surviving_rows(hyp, joint, self.onset_prior.prune)
        if rows is not None:
            hyp, joint = hyp.take(rows), joint[rows]
            if slots is not None:
                slots = slots.keeping(hyp.slot)
            if not (hyp.node < 0).any():
                next_onset = np.inf  # no task waits: no more slots
        refined: list[Seed] = []
        if decide and slots is not None and slots.seeds:
            wanted = slots_to_refine(
                hyp.slot, hyp.task, hyp.node < 0, joint, slots.seeds, self.n_tasks
            )
            if wanted:
                keep = np.flatnonzero(~np.isin(hyp.slot, wanted))
                rows = keep if rows is None else rows[keep]
                hyp = hyp.take(keep)
                # by first sample, as the replay stacks them
                refined = sorted((slots.seeds[s] for s in wanted), key=lambda x: x.first)
                slots = slots.without(wanted)
        if t >= next_onset:
            n_before = hyp.size
            nodes = (self._nodes, self._nodes_log_prior) if self._coarse else (None, None)
            # a refined slot rejoins below: a new slot must not take its id
            first_slot = max([int(hyp.slot.max(initial=-1)), *(seed.slot for seed in refined)]) + 1
            hyp, source, next_onset = spawn_rows(
                hyp,
                next_onset,
                t,
                self.onset_prior,
                self._rates,
                self.log_prior,
                *nodes,
                first_slot=first_slot,
            )
            kept = np.arange(state.loglik.size) if rows is None else rows
            if slots is not None:
                slots = slots.adding(self._seeds(state, hyp, n_before, kept[source], slots))
            rows = np.concatenate([kept, kept[source]])
        for seed in refined:
            hyp = concatenate(hyp, self._full_slot(seed))
        return _Plan(hyp, rows, next_onset, slots, refined)

    def _seeds(
        self,
        state: GridFilterState,
        hyp: GridHypotheses,
        n_before: int,
        source: NDArray[np.intp],
        slots: SlotReplay,
    ) -> dict[int, Seed]:
        """The seeds of the coarse slots just spawned (rows ``n_before`` on of ``hyp``)."""
        seeds = {}
        for g in range(0, hyp.size - n_before, self._nodes.size):
            h, src = n_before + g, int(source[g])
            k = int(hyp.task[h])
            seeds[int(hyp.slot[h])] = Seed(
                int(hyp.slot[h]),
                k,
                float(hyp.onset[h]),
                float(hyp.log_mass[h] - self._nodes_log_prior[k, 0]),
                state.mean[src].copy(),
                state.cov[src].copy(),
                float(state.loglik[src]),
                None if state.timing is None else float(state.timing[src]),
                slots.n_next,
            )
        return seeds

    def _full_slot(self, seed: Seed) -> GridHypotheses:
        """The hypotheses of ``seed``'s slot at every alpha node."""
        A, k = self.n_alpha, seed.task
        return GridHypotheses(
            np.full(A, k),
            np.arange(A),
            np.full(A, seed.onset),
            self._rates[k].copy(),
            seed.log_onset + self.log_prior[k],
            np.full(A, seed.slot),
        )

    def _replayed(
        self, seeds: list[Seed], slots: SlotReplay
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
        """The full slots of ``seeds`` (stacked) after the samples ``slots`` logged."""
        return replay(seeds, slots.samples, self.basis, self._rates, self._noise, self._noise_time)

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
            Seconds on the stream's clock (since the onset when ``onset_step=0``).
        y : array, shape (n_human,)
            NaN marks occluded components; an all-NaN sample only moves the time.
        """
        observed = ~np.isnan(y)
        if not observed.any():
            return self.propagate(state, t)
        plan = self._plan(state, t)
        hyp = plan.hypotheses
        B, n = hyp.size, state.mean.shape[1]
        n_main = B - self.n_alpha * len(plan.refined)
        # one output buffer: the main rows are gathered from the state as the update reads
        # them, the refined slots are replayed and then take this sample in their segment
        mean, cov = np.empty((B, n)), np.empty((B, n, n))
        increment, d2 = np.empty(B), np.empty(B)
        noise, elapsed = self._noise[hyp.task], t - hyp.onset
        loglik, timing = [state.loglik], [state.timing]
        if plan.rows is not None:
            loglik = [state.loglik[plan.rows]]
            timing = [None if state.timing is None else state.timing[plan.rows]]
        segments = [(slice(0, n_main), state.mean, state.cov, plan.rows)]
        if plan.refined:
            m0, c0, ll0, tm0 = self._replayed(plan.refined, state.replay)
            segments.append((slice(n_main, B), m0, c0, None))
            loglik.append(ll0)
            timing.append(tm0)
        for seg, m0, c0, source in segments:
            # the update computes every hypothesis' innovation distance; the gate reads it
            # (the update is thrown away for an outlier)
            increment[seg] = grid_step(
                self.basis,
                hyp.rate[seg],
                m0,
                c0,
                noise[seg],
                elapsed[seg],
                y,
                d2[seg],
                source,
                (mean[seg], cov[seg]),
            )[2]
        before = np.concatenate(loglik) if len(loglik) > 1 else loglik[0]
        timing_before = None
        if state.timing is not None:
            timing_before = np.concatenate(timing) if len(timing) > 1 else timing[0]
        joint = (before if timing_before is None else timing_before) + hyp.log_mass
        if screen(self.gate, d2, joint, hyp.task, int(observed.sum()))[0]:
            state = self.propagate(state, t)  # the heaviest hypotheses judged it an outlier
            return dataclasses.replace(state, n_outliers=state.n_outliers + 1)
        if timing_before is not None:
            weight = timing_weight(t - state.t_seen, self._noise_time)[hyp.task]  # per task
            timing_before = timing_before + weight * increment
        slots = plan.replay
        if slots is not None:
            slots = slots.logged(t, y, t - state.t_seen)
        return GridFilterState(
            mean,
            cov,
            before + increment,
            state.n_observed + int(observed.sum()),
            t,
            state.n_outliers,
            timing_before,
            t,
            hyp,
            plan.next_onset,
            slots,
            evidence=state.evidence.after(t - state.t_seen, self._task_time),
        )

    # ---------------------------------------------------------------- beliefs
    def _rows(self, state: GridFilterState, k: int) -> NDArray[np.intp]:
        """Task ``k``'s rows; found once per :class:`GridHypotheses` (states share one)."""
        hyp = state.hypotheses
        memo = self._task_rows
        if memo is None or memo[0] is not hyp:
            memo = (hyp, [np.flatnonzero(hyp.task == j) for j in range(self.n_tasks)])
            self._task_rows = memo
        return memo[1][k]

    def log_evidence(self, state: GridFilterState) -> FloatArray:
        """``log sum_h p(y | h) p(h)`` of every task (h over its onsets and alphas)."""
        joint = state.loglik + state.hypotheses.log_mass
        return np.array([logsumexp(joint[self._rows(state, k)]) for k in range(self.n_tasks)])

    def _best(self, state: GridFilterState, k: int, values: FloatArray) -> int:
        """Task ``k``'s row of the largest ``values + log_mass``."""
        rows = self._rows(state, k)
        return int(rows[np.argmax(values[rows] + state.hypotheses.log_mass[rows])])

    def task_scores(self, state: GridFilterState) -> FloatArray:
        """Scores by the estimator's rule (:func:`~.grid.posterior.rule_scores`).

        The plug-in score is the likelihood at the task's most probable hypothesis by the
        untempered evidence, so tempering the timing never changes the recognition. With
        ``temper_tasks`` both rules' scores are raised to the stream's evidence power
        (:class:`phasefilter.model.correlation.EvidenceCount`).
        """
        best = [self._best(state, k, state.loglik) for k in range(self.n_tasks)]
        scores = rule_scores(self.rule, state.loglik[best], self.log_evidence(state))
        return state.evidence.power * scores

    def alpha_posterior(self, state: GridFilterState, k: int) -> AlphaPosterior:
        """The alpha posterior of task ``k``, marginal over the onset.

        Without a latent onset it equals the batch :func:`alpha_posterior`. Its own
        :meth:`~AlphaPosterior.phase_map` puts the onset at ``t = 0``; the estimator's
        :meth:`phase_map` keeps every onset.
        """
        hyp, rows, lp = state.hypotheses, self._rows(state, k), self.log_prior[k]
        loglik = marginal_over_onsets(hyp, state.loglik, rows, lp)
        joint = loglik + lp
        log_prob = log_normalize(joint)
        evidence = float(joint[0] - log_prob[0]) if np.isfinite(log_prob[0]) else logsumexp(joint)
        timing = None
        if state.timing is not None:
            timing = marginal_over_onsets(hyp, state.timing, rows, lp)
            log_prob = log_normalize(timing + lp)
        return AlphaPosterior(
            self.alphas[k],
            lp,
            loglik,
            log_prob,
            evidence,
            state.n_observed,
            self.log_prior_density[k],
            timing,
        )

    def onset_posterior(self, state: GridFilterState, k: int) -> tuple[FloatArray, FloatArray]:
        """Task ``k``'s posterior over the movement's onset.

        Returns
        -------
        onsets : array, shape (n_onsets,)
            Increasing onset times (s on the stream's clock); ``inf`` stands for "not
            started yet" (the waiting hypothesis).
        prob : array, shape (n_onsets,)
            Their posterior probabilities (the timing weights within the task), summing to one.
        """
        hyp, rows = state.hypotheses, self._rows(state, k)
        onset = np.where(hyp.node[rows] < 0, np.inf, hyp.onset[rows])
        p = np.exp(log_normalize(state.within[rows] + hyp.log_mass[rows]))
        onsets, index = np.unique(onset, return_inverse=True)
        return onsets, np.bincount(index, p, minlength=onsets.size)

    def weight_posterior(
        self, state: GridFilterState, k: int, average: bool = True, components: bool = True
    ) -> WeightPosterior:
        """Mixture over the continuous timing posterior, or the MAP hypothesis' Gaussian."""
        model = self.models[k]
        pm, row = self._prediction_map(state, k, average)
        if not average:
            h = int(row[0])
            return model.from_human_posterior(state.mean[h], state.cov[h], pm, state.n_observed)
        rows, cov_index = np.unique(row, return_inverse=True)
        return model.mixture_from_human(
            pm, state.mean[row], state.cov[rows], cov_index, state.n_observed, components
        )

    def robot_mean(
        self, state: GridFilterState, k: int, t: FloatArray, average: bool = True
    ) -> FloatArray:
        """Robot mean trajectory without forming covariances, shape (n_t, n_robot)."""
        model = self.models[k]
        pm, row = self._prediction_map(state, k, average)
        mean_r = model.robot_mean_given_human(state.mean[row])
        blocks = mean_r.reshape(len(pm.weights), model.n_robot, model.n_basis)
        return mixture_robot_mean(pm.weights, self.basis, pm.component_phases(t), blocks)

    def moments(self, state: GridFilterState) -> tuple[FloatArray, FloatArray]:
        """Per task the moment-matched Gaussian over ``(alpha, w_H)`` of its hypotheses.

        A waiting hypothesis stands for every alpha: its alpha is the prior's mean, with the
        prior's variance.
        """
        hyp = state.hypotheses
        n = state.mean.shape[1] + 1
        mean, cov = np.zeros((self.n_tasks, n)), np.zeros((self.n_tasks, n, n))
        waiting = hyp.node < 0
        alpha = np.where(
            waiting, self._alpha_prior[hyp.task, 0], hyp.rate * self.durations[hyp.task]
        )
        alpha_var = np.where(waiting, self._alpha_prior[hyp.task, 1], 0.0)
        joint = state.within + hyp.log_mass
        for k in range(self.n_tasks):
            rows = self._rows(state, k)
            p = np.exp(log_normalize(joint[rows]))
            x = np.concatenate([alpha[rows, None], state.mean[rows]], axis=1)
            mean[k] = p @ x
            dev = x - mean[k]
            cov[k] = np.einsum("a,an,am->nm", p, dev, dev)
            cov[k, 1:, 1:] += np.einsum("a,anm->nm", p, state.cov[rows])
            cov[k, 0, 0] += p @ alpha_var[rows]
        return mean, cov
