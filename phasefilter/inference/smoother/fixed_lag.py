"""Online fixed-lag smoothing on ``gtsam.IncrementalFixedLagSmoother``.

:class:`FixedLagSmoother` has the online interface of :class:`phasefilter.OnlineFilter`
(``update``, ``belief``, ``reset``, ``weight_posterior``, ``predict``), each update revising
the recent past (:meth:`FixedLagSmoother.window`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_choice, check_scalar
from phasefilter.inference.smoother.factors import (
    clipped_log_rate,
    graph_keys,
    motion_whitener,
    segment_factor,
    unit_noise,
)
from phasefilter.inference.smoother.problem import LIKELY, TaskProblem, gtsam_module, make_problem
from phasefilter.inference.smoother.smooth_result import SmoothResult, TaskSmooth
from phasefilter.io.session import Session
from phasefilter.model.library import TaskModels
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.promp import InteractionModel

DEFAULT_LAG = 1.0  # s
#: ISAM2 relinearises a variable's factors when its estimate moves by more than this (per
#: component). The whitened weights touch every factor in the window, and gtsam's default
#: of 0.1 relinearised all of them at most updates during a movement (20-40 ms each for 3
#: tasks); the observations are linear in the weights (only their coupling with the phase
#: is not), so a stale weight linearisation costs little.
RELINEARIZE_WEIGHTS = 0.5  # in prior stds (eps is whitened)
RELINEARIZE_PHASE = 0.1  # phase and log rate


class FixedLagSmoother:
    """Online fixed-lag smoothing with the online interface of :class:`phasefilter.OnlineFilter`.

    One ``gtsam.IncrementalFixedLagSmoother`` per task holds the phase states of the last
    ``lag`` seconds and the weights (their key is re-stamped at every update so it never
    leaves the window); older states are marginalised. Each update revises the recent past
    (:meth:`window`). Task probabilities come from a forward Kalman filter bank run
    alongside (the smoother has no evidence of its own).

    Parameters
    ----------
    library : TaskModels
    lag : float
        Window length (s).
    tasks : {"likely", "all"}
        ``"likely"`` (default): a task whose forward probability falls below
        :data:`phasefilter.inference.smoother.solve.LIKELY` (and is not the most probable)
        stops being smoothed until :meth:`reset`; its belief is then the forward Kalman
        filter's. A wrong task fits badly, so its estimates keep moving and ISAM2 keeps
        relinearising it: it cost most of a 3-task update. ``"all"`` smooths every task.
    keep_history : bool
        Keep each state's estimate as it leaves the window (what :func:`phasefilter.smooth`
        with ``method="fixed-lag"`` reports for every sample). It costs a marginal per
        sample and task (about a third of an update here), so online use leaves it off.
    **options
        ``onset_std``, ``rate_noise``, ``rate_std``, ``temper_tasks`` as for the Kalman
        filter (the task probabilities are the forward filter's).
    """

    def __init__(
        self,
        library: TaskModels,
        lag: float = DEFAULT_LAG,
        *,
        tasks: str = "likely",
        keep_history: bool = False,
        **options: Any,
    ) -> None:
        from phasefilter.inference.online import OnlineFilter

        if not isinstance(library, TaskModels):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        self.lag = check_scalar(lag, "lag", minimum=0.0, strict_min=True)
        self.library = library
        self.keep_history = bool(keep_history)
        self.prune = check_choice(tasks, "tasks", ("likely", "all")) == "likely"
        self._forward = OnlineFilter(library, "kalman", **options)
        # the window's graphs take the noise settings; temper_tasks is the forward filter's
        self.options = {k: v for k, v in options.items() if k != "temper_tasks"}
        self.reset()

    def __repr__(self) -> str:
        return (
            f"FixedLagSmoother(n_tasks={len(self._tasks)}, lag={self.lag:.3g} s, "
            f"n_samples={self._belief.n_samples})"
        )

    def reset(self) -> None:
        """Forget every sample."""
        self._forward.reset()
        names = self.library.names
        self._tasks = [
            _LagTask(self.library[n], self.lag, self.options, self.keep_history) for n in names
        ]
        self._generation = 0
        self._active = [True] * len(names)
        self.dropped: dict[str, int] = {}  # task -> samples seen when it stopped being smoothed
        self.revived = 0  # how often a dropped task was smoothed again from the start
        self._samples: list[tuple[float, FloatArray, bool]] = []  # a revival replays them
        self._belief = self._forward.belief

    @property
    def belief(self) -> Any:
        """The latest :class:`phasefilter.Belief`."""
        return self._belief

    def update(self, t: float, y: ArrayLike) -> Any:
        """Add one sample (seconds since onset; NaN = not seen); returns a Belief.

        The belief's phase and alpha are the smoother's at ``t``; its task probabilities
        the forward filter's. Its weights and predictions can be read until the next update
        (the smoother revises them in place).
        """
        from phasefilter.inference.belief import Belief

        seen_outliers = self._forward.belief.n_outliers
        forward = self._forward.update(t, y)  # validates the sample
        # the forward filter's chi-square gate (on its predictive distribution) decides
        # what is an outlier; judged by the noise alone, a lagging estimate gated good
        # samples and never caught up (phase +-2 std coverage 0.855 on streaming sessions)
        outlier = forward.n_outliers > seen_outliers
        t = float(t)
        y = np.asarray(y, dtype=np.float64)
        p = np.exp(forward.log_probabilities)
        best = int(np.argmax(p))
        latest: list[tuple[FloatArray, FloatArray] | None] = []
        maps = {}
        for k, name in enumerate(self.library.names):
            if self.prune and self._active[k] and p[k] < LIKELY and k != best:
                self._active[k] = False
                self.dropped[name] = forward.n_samples
            elif not self._active[k] and (p[k] >= LIKELY or k == best):
                self._revive(k)
            task = self._tasks[k]
            if not self._active[k]:
                latest.append(None)
                maps[name] = forward._phase_map(k)
                continue
            task.update(t, y, outlier)
            latest.append(task.latest())
            maps[name] = PhaseMap.from_gaussian(t, *latest[-1], task.model.duration)
        if self.prune:  # a revival replays them; without pruning nothing needs them
            self._samples.append((t, y.copy(), outlier))
        self._generation += 1
        generation = self._generation

        def weights(k: int, average: bool, components: bool = True) -> Any:
            if generation != self._generation:
                raise ValueError(
                    "Expected the latest fixed-lag belief for weights and predictions (the "
                    "smoother revises its weights at every update); read smoother.belief"
                )
            if latest[k] is None:  # no longer smoothed: the forward filter's
                return forward._weight_posterior(k, average, components)
            return self._latest_task(k, t, latest[k]).weight_posterior(-1, average)

        self._belief = Belief(
            t,
            forward.n_samples,
            forward.names,
            forward.log_probabilities,
            "fixed-lag",
            maps,
            tuple(task.model for task in self._tasks),
            weights,
            forward.n_outliers,
        )
        return self._belief

    def _revive(self, k: int) -> None:
        """Smooth task ``k`` again: a fresh smoother fed every sample so far (a replay).

        Pruning is then only a saving: a revived task's estimates equal those of a smoother
        that never dropped it, at the cost of one long update.
        """
        name = self.library.names[k]
        task = _LagTask(self.library[name], self.lag, self.options, self.keep_history)
        for t, y, outlier in self._samples:
            task.update(t, y, outlier)
        self._tasks[k] = task
        self._active[k] = True
        del self.dropped[name]
        self.revived += 1

    def _latest_task(self, k: int, t: float, timing: tuple[FloatArray, FloatArray]) -> TaskSmooth:
        """Task ``k`` now: its newest phase state and its weights (correlation dropped)."""
        task = self._tasks[k]
        w_mean, w_cov = task.weights()
        mean, cov = timing
        return TaskSmooth(
            self.library.names[k],
            task.model,
            "variable",
            np.array([t]),
            mean[None],
            cov[None],
            np.zeros((1, 2, w_mean.size)),
            w_mean,
            0.5 * (w_cov + w_cov.T),
            0.0,
            task.n_observed,
        )

    def weight_posterior(self, task: str | None = None, average: bool = True) -> Any:
        """The latest belief's :meth:`~phasefilter.Belief.weight_posterior`."""
        return self._belief.weight_posterior(task, average)

    def predict(self, t_query: ArrayLike, task: str | None = None, **kwargs: Any) -> Any:
        """The latest belief's :meth:`~phasefilter.Belief.predict` (same arguments)."""
        return self._belief.predict(t_query, task, **kwargs)

    def window(self, task: str | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The revised recent past of ``task``: times, phase means and stds in the window."""
        return self._tasks[self._belief.index(task)].window()

    def weights(self, task: str) -> tuple[FloatArray, FloatArray]:
        """Current mean and covariance of ``task``'s human weights."""
        return self._tasks[self.library.index(task)].weights()


class _LagTask:
    """One task's incremental fixed-lag smoother."""

    def __init__(
        self, model: InteractionModel, lag: float, options: dict[str, Any], keep_history: bool
    ) -> None:
        self.model, self.lag, self.options = model, lag, options
        self.keep_history = keep_history
        self.first_live = 0  # index of the oldest state still in the window
        self.t: list[float] = []
        self.problem: TaskProblem | None = None
        self.smoother: Any = None
        self.last = np.zeros(2)
        self.retired: dict[int, tuple[FloatArray, FloatArray]] = {}
        self.n_observed = 0

    def _problem(self, t: float, y: FloatArray) -> TaskProblem:
        return make_problem(self.model, np.array([t]), y[None, :], **self.options)

    def update(self, t: float, y: FloatArray, outlier: bool = False) -> None:
        gtsam = gtsam_module()
        w_key, x_key, _ = graph_keys()
        i = len(self.t)
        factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        if i == 0:
            first = self._problem(t, y)
            self.base = first
            params = gtsam.ISAM2Params()
            params.relinearizeSkip = 1
            params.setRelinearizeThreshold(_relinearize_threshold(first.rank))
            # QR: Cholesky declares the stiff phase chain of a badly fitting task indeterminate
            params.setFactorization("QR")
            self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag, params)
            prior = gtsam.PriorFactorVector(w_key, np.zeros(first.rank), unit_noise(first.rank))
            factors.add(prior)
            factors.add(
                gtsam.PriorFactorVector(
                    x_key(0),
                    first.prior_mean,
                    gtsam.noiseModel.Gaussian.Covariance(first.prior_cov),
                )
            )
            values.insert(w_key, np.zeros(first.rank))
            values.insert(x_key(0), first.prior_mean.copy())
            x_new = first.prior_mean.copy()
            problem = first
            states, local = np.array([0]), np.array([0])
            whitener = np.zeros((0, 2, 2))
        else:
            dt = t - self.t[-1]
            x_new = np.array([self.last[0] + np.exp(self.last[1]) * dt, self.last[1]])
            values.insert(x_key(i), x_new)
            t_pair = np.array([self.t[-1], t])
            y_pair = np.vstack([np.full(y.shape, np.nan), y])
            problem = TaskProblem(
                self.model,
                t_pair,
                y_pair,
                self.base.factor,
                self.base.prior_mean,
                self.base.prior_cov,
                self.base.rate_noise,
                self.base.gate,
            )
            states, local = np.array([i - 1, i]), np.array([0, 1])
            whitener = motion_whitener(
                problem, clipped_log_rate(problem, self.last[1:2]), np.array([dt])
            )
        # an outlier (the forward filter's gate) counts as a sample not seen
        rows = np.arange(0 if outlier else problem.n_observed)
        if states.size > 1 or rows.size:
            factors.add(segment_factor(problem, local, rows, whitener, states))
        stamps.insert((w_key, t))
        stamps.insert((x_key(i), t))
        # keep the estimates of the states this update will marginalise
        while self.first_live < len(self.t) and self.t[self.first_live] < t - self.lag:
            if self.keep_history:
                self.retired[self.first_live] = self._marginal(self.first_live)
            self.first_live += 1
        self.smoother.update(factors, values, stamps)
        self.n_observed += 0 if outlier else int(np.sum(~np.isnan(y)))
        self.t.append(t)
        self.last = self.smoother.calculateEstimateVector(x_key(i))

    def _marginal(self, j: int) -> tuple[FloatArray, FloatArray]:
        _, x_key, _ = graph_keys()
        return (
            self.smoother.calculateEstimateVector(x_key(j)),
            self.smoother.marginalCovariance(x_key(j)),
        )

    def latest(self) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the newest phase state."""
        return self._marginal(len(self.t) - 1)

    def window(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Phase states still in the window: times, z means and z stds."""
        live = range(self.first_live, len(self.t))
        stats = [self._marginal(j) for j in live]
        z = np.array([m[0] for m, _ in stats])
        z_std = np.sqrt(np.array([c[0, 0] for _, c in stats]))
        return np.array([self.t[j] for j in live]), z, z_std

    def weights(self) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance of the human weights."""
        w_key, _, _ = graph_keys()
        eps = self.smoother.calculateEstimateVector(w_key)
        cov = self.smoother.marginalCovariance(w_key)
        L = self.base.factor
        return self.base.weights_h(eps), L @ cov @ L.T

    def states(self) -> tuple[FloatArray, FloatArray]:
        """Each state's last estimate: retired ones as they left, live ones now."""
        if not self.keep_history:
            raise ValueError("Expected a FixedLagSmoother(..., keep_history=True) for states()")
        out = [self.retired.get(j) or self._marginal(j) for j in range(len(self.t))]
        return np.stack([m for m, _ in out]), np.stack([c for _, c in out])


def _relinearize_threshold(rank: int) -> Any:
    """Gtsam's per-variable-type relinearisation thresholds: weights ``w``, phase states ``x``."""
    gtsam = gtsam_module()
    thresholds = gtsam.ISAM2ThresholdMap()
    thresholds.insert(("w", np.full((rank, 1), RELINEARIZE_WEIGHTS)))
    thresholds.insert(("x", np.full((2, 1), RELINEARIZE_PHASE)))
    return thresholds


def smooth_fixed_lag(
    library: TaskModels,
    session: Session,
    lag: float,
    forward: Any,
    progress: bool,
    options: dict[str, Any],
    tasks: str = "likely",
) -> SmoothResult:
    """Every sample's timing as the fixed-lag smoother knew it ``lag`` s after it.

    A task the smoother stopped smoothing (``tasks="likely"``) is left out with its reason.
    """
    smoother = FixedLagSmoother(library, lag, tasks=tasks, keep_history=True, **options)
    steps = range(session.n_samples)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="fixed-lag smoothing", unit="sample")
    for j in steps:
        smoother.update(session.t[j], session.y[j])
    done, failures = {}, {}
    for k, name in enumerate(library.names):
        if name in smoother.dropped:
            failures[name] = (
                f"left out: forward probability below {LIKELY:g} after "
                f"{smoother.dropped[name]} samples (tasks='all' smooths it)"
            )
            continue
        lag_task = smoother._tasks[k]
        mean, cov = lag_task.states()
        w_mean, w_cov = lag_task.weights()
        done[name] = TaskSmooth(
            name,
            library[name],
            "variable",
            session.t.copy(),
            mean,
            cov,
            np.zeros((mean.shape[0], 2, w_mean.size)),
            w_mean,
            0.5 * (w_cov + w_cov.T),
            float(forward.log_evidence_increments[:, k].sum()),
            int(np.sum(~np.isnan(session.y))),
        )
    return SmoothResult(
        library.names,
        "fixed-lag",
        "variable",
        done,
        forward.log_probabilities[-1].copy(),
        session,
        failures,
    )
