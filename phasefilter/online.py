"""The stateful online filter a robot program calls in its control loop.

``OnlineFilter`` is the only mutable object of the package: it holds the current state of a
pure filter (:mod:`phasefilter.grid` recursive form or :mod:`phasefilter.kalman`) and
returns immutable :class:`Belief` snapshots. A rejected sample leaves it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._validation import check_choice, check_float_array, check_phase_times, check_scalar
from phasefilter.demos import Session
from phasefilter.grid import (
    DEFAULT_N_ALPHA,
    DEFAULT_WIDEN,
    BankSummary,
    GridFilterState,
    HypothesisBank,
    PhasePosterior,
    grid_filter_init,
    grid_filter_update,
    predict_over_alphas,
)
from phasefilter.kalman import (
    DEFAULT_ONSET_STD,
    N_PHASE_STATES,
    KalmanBankState,
    kalman_bank_init,
    kalman_bank_update,
)
from phasefilter.promp import TrajectoryDistribution, WeightPosterior, trajectory_from_weights
from phasefilter.tasks import RULES, TaskLibrary

FloatArray = NDArray[np.float64]
METHODS = ("grid", "kalman")


class Estimate(NamedTuple):
    """A scalar estimate and its standard deviation."""

    value: float
    std: float


@dataclass(frozen=True, slots=True)
class Belief:
    """What the filter believes after the latest sample.

    Attributes
    ----------
    t : float
        Time of the latest sample (s since onset); 0 before any sample.
    n_samples : int
        Samples received (including all-NaN ones).
    names : tuple of str
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(task | samples)``.
    alpha : dict of str to Estimate
        Per task: the MAP temporal scaling (grid) or current rate times D_nom (kalman),
        with its standard deviation.
    phase : dict of str to Estimate
        Per task: the current phase (clipped to [0, 1]) and its standard deviation.
    method : str
    """

    t: float
    n_samples: int
    names: tuple[str, ...]
    log_probabilities: FloatArray
    alpha: dict[str, Estimate]
    phase: dict[str, Estimate]
    method: str

    @property
    def task(self) -> str:
        """Most probable task."""
        return self.names[int(np.argmax(self.log_probabilities))]

    @property
    def probabilities(self) -> dict[str, float]:
        """Task name to probability (sums to one)."""
        return dict(zip(self.names, np.exp(self.log_probabilities).tolist(), strict=True))


@dataclass(frozen=True, slots=True)
class FilterHistory:
    """Beliefs over time, one row per sample (``OnlineFilter(record=True)``).

    Attributes
    ----------
    names : tuple of str
    t : array, shape (n_samples,)
    y : array, shape (n_samples, n_human)
        The raw samples, NaN where occluded: together with ``t`` a recorded session.
    probabilities : array, shape (n_samples, n_tasks)
    alpha, alpha_std, phase, phase_std : arrays, shape (n_samples, n_tasks)
    method : str
    """

    names: tuple[str, ...]
    t: FloatArray
    y: FloatArray
    probabilities: FloatArray
    alpha: FloatArray
    alpha_std: FloatArray
    phase: FloatArray
    phase_std: FloatArray
    method: str

    def to_session(self, **metadata: Any) -> Session:
        """The recorded samples as a :class:`phasefilter.Session` (e.g. for offline smoothing)."""
        return Session(self.t, self.y, {"filter": self.method, **metadata})


class OnlineFilter:
    """Feed human samples as they arrive; read task, phase, speed and robot prediction.

    Parameters
    ----------
    library : TaskLibrary
        Task models; they must share one basis (fit them with the same ``n_basis``).
    method : {"grid", "kalman"}
        ``"grid"``: the paper's alpha grid, one Gaussian per (task, alpha) updated per sample;
        after every sample it equals the batch :meth:`TaskLibrary.recognize` on all samples
        so far. ``"kalman"``: the joint phase-and-weights EKF per task, which follows
        speed changes within a movement and an uncertain onset.
    n_alpha : int
        Grid size per task (grid method).
    widen : float
        Grid widening (grid method), see :func:`phasefilter.grid.alpha_grid`.
    rule : {"plugin", "marginal"}
        Task-recognition rule of the grid method (the Kalman bank always uses its
        predictive likelihoods).
    record : bool
        Keep every sample and belief; :meth:`history` returns them as arrays.
    onset_std, rate_noise, rate_std :
        Kalman settings, see :func:`phasefilter.kalman.kalman_bank_init`.
    """

    def __init__(
        self,
        library: TaskLibrary,
        method: str = "grid",
        n_alpha: int = DEFAULT_N_ALPHA,
        *,
        widen: float = DEFAULT_WIDEN,
        rule: str = "plugin",
        record: bool = False,
        onset_std: float = DEFAULT_ONSET_STD,
        rate_noise: float | None = None,
        rate_std: float | None = None,
    ) -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        self.library = library
        self.method = check_choice(method, "method", METHODS)
        self.rule = check_choice(rule, "rule", RULES)
        self.record = bool(record)
        self._models = tuple(library[name] for name in library.names)
        self._basis = self._models[0].basis
        if self.method == "grid":
            self._bank = HypothesisBank.from_models(self._models, n_alpha, widen)
            self._init = lambda: grid_filter_init(self._models, self._bank)
        else:
            self._kalman_config, prior = kalman_bank_init(
                self._models, onset_std, rate_noise, rate_std
            )
            self._init = lambda: prior
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget every sample (and the recorded history)."""
        self._state: GridFilterState | KalmanBankState = self._init()
        if self.method == "grid":
            # The update writes into a spare pair of buffers, then the two pairs swap: no
            # (n_hyp, n, n) allocation per sample, and a failed update leaves the state intact.
            self._spare = (np.empty_like(self._state.mean), np.empty_like(self._state.cov))
            self._summary = BankSummary.from_bank(self._bank, self._state.loglik)
        self._t = 0.0
        self._n_samples = 0
        self._records: list[tuple[float, FloatArray, Belief]] = []
        self._belief = self._make_belief()

    @property
    def belief(self) -> Belief:
        """The latest belief (the prior before any sample)."""
        return self._belief

    @property
    def n_human(self) -> int:
        """Number of human DoFs P a sample must have."""
        return self.library.n_human

    def update(self, t: float, y: ArrayLike) -> Belief:
        """Take one sample.

        Parameters
        ----------
        t : float
            Seconds since onset, >= 0 and not before the previous sample.
        y : array_like, shape (n_human,)
            NaN marks occluded components; an all-NaN sample advances time only.

        Returns
        -------
        Belief

        Raises
        ------
        ValueError, TypeError
            On a bad sample; the filter state is then unchanged.
        """
        t = check_scalar(t, "t", minimum=0.0)
        if t < self._t:
            raise ValueError(
                f"Expected t >= {self._t} (the previous sample's time; time must not go "
                f"backwards), got {t}"
            )
        y = check_float_array(y, "y", ndim=1, allow_nan=True)
        if y.shape != (self.n_human,):
            raise ValueError(f"Expected y with shape ({self.n_human},), got {y.shape}")
        if self.method == "grid":
            state = grid_filter_update(self._basis, self._bank, self._state, t, y, self._spare)
            if state is not self._state:
                self._spare = (self._state.mean, self._state.cov)
                self._summary = BankSummary.from_bank(self._bank, state.loglik)
        else:
            state = kalman_bank_update(self._kalman_config, self._state, t, y)
        self._state, self._t = state, t
        self._n_samples += 1
        self._belief = self._make_belief()
        if self.record:
            self._records.append((t, y.copy(), self._belief))
        return self._belief

    # --------------------------------------------------------------- beliefs
    def phase_posteriors(self) -> tuple[PhasePosterior, ...]:
        """Alpha posterior of every task (grid method only)."""
        if self.method != "grid":
            raise ValueError("Expected method='grid' for phase_posteriors, got 'kalman'")
        n_obs = self._state.n_observed
        return tuple(
            self._summary.posterior(self._bank, k, n_obs) for k in range(self._bank.n_tasks)
        )

    def _make_belief(self) -> Belief:
        names = self.library.names
        if self.method == "grid":
            summary, bank = self._summary, self._bank
            scores = summary.scores(self.rule)
            prob = np.exp(summary.log_prob)
            mean = (prob * bank.alphas).sum(axis=1)
            std = np.sqrt(np.maximum((prob * (bank.alphas - mean[:, None]) ** 2).sum(axis=1), 0.0))
            map_alpha = bank.alphas[np.arange(bank.n_tasks), summary.map_index]
            scale = self._t / np.array([m.duration for m in self._models])
            alpha = {n: Estimate(float(map_alpha[k]), float(std[k])) for k, n in enumerate(names)}
            phase = {
                n: Estimate(float(np.clip(mean[k] * scale[k], 0.0, 1.0)), float(std[k] * scale[k]))
                for k, n in enumerate(names)
            }
        else:
            state = self._state
            scores = state.loglik.copy()
            dur = self._kalman_config.duration
            var_z, var_r = state.cov[:, 0, 0], state.cov[:, 1, 1]
            alpha = {
                n: Estimate(float(state.mean[k, 1] * dur[k]), float(np.sqrt(var_r[k]) * dur[k]))
                for k, n in enumerate(names)
            }
            phase = {
                n: Estimate(float(np.clip(state.mean[k, 0], 0.0, 1.0)), float(np.sqrt(var_z[k])))
                for k, n in enumerate(names)
            }
        joint = scores + self.library.log_prior
        joint -= joint.max()
        log_probs = joint - np.log(np.exp(joint).sum())
        return Belief(self._t, self._n_samples, names, log_probs, alpha, phase, self.method)

    # ------------------------------------------------------------ prediction
    def _task_index(self, task: str | None) -> int:
        return self.library.index(task or self._belief.task)

    def _kalman_phase(self, k: int, t_query: FloatArray) -> FloatArray:
        mean = self._state.mean[k]
        return mean[0] + mean[1] * (t_query - self._t)

    def _grid_posterior(self, k: int, i: int) -> WeightPosterior:
        """Full weight posterior of hypothesis (task k, grid value i)."""
        h = k * self._bank.n_alpha + i
        state = self._state
        return self._models[k].from_human_posterior(
            state.mean[h], state.cov[h], float(self._bank.alphas[k, i]), state.n_observed
        )

    def weight_posterior(self, task: str | None = None) -> WeightPosterior:
        """Full weight posterior of ``task`` (default the most probable).

        At the task's MAP alpha (grid) or current phase rate (kalman); the robot blocks are
        recovered exactly from the prior cross-covariance.
        """
        k = self._task_index(task)
        model = self._models[k]
        state = self._state
        if self.method == "grid":
            return self._grid_posterior(k, int(self._summary.map_index[k]))
        alpha = max(float(state.mean[k, 1] * model.duration), 1e-12)
        s = slice(N_PHASE_STATES, None)
        return model.from_human_posterior(
            state.mean[k, s], state.cov[k, s, s], alpha, state.n_observed
        )

    def predict(
        self,
        t_query: ArrayLike,
        task: str | None = None,
        *,
        average: bool = False,
        full_cov: bool = False,
        include_noise: bool = False,
        min_weight: float = 1e-6,
    ) -> TrajectoryDistribution:
        """Conditioned trajectory distribution of ``task`` (default the most probable).

        Parameters
        ----------
        t_query : array_like, shape (n_steps,)
            Seconds since onset.
        task : str, optional
        average : bool
            Grid method: average over the alpha posterior (moment-matched mixture) instead
            of the MAP alpha. Ignored by the Kalman method, which predicts with its current
            phase and rate (phase uncertainty is not propagated into the bands).
        full_cov, include_noise :
            As in :meth:`InteractionProMP.predict`.
        min_weight : float
            With ``average``, alphas of lower posterior probability are skipped.
        """
        t_query = check_phase_times(t_query, "t_query")
        k = self._task_index(task)
        model = self._models[k]
        noise = model.noise_var if include_noise else None
        if self.method == "kalman":
            post = self.weight_posterior(self.library.names[k])
            psi = self._basis(self._kalman_phase(k, t_query))
            return trajectory_from_weights(
                psi, post.mean, post.cov, model.n_human, noise, full_cov, t_query
            )
        return predict_over_alphas(
            model,
            self._summary.posterior(self._bank, k, self._state.n_observed),
            lambda i: self._grid_posterior(k, i),
            t_query,
            average=average,
            min_weight=min_weight,
            full_cov=full_cov,
            include_noise=include_noise,
        )

    def predict_robot_mean(self, t_query: ArrayLike, task: str | None = None) -> FloatArray:
        """Only the robot mean trajectory, the cheap path for a control loop.

        Parameters
        ----------
        t_query : array_like, shape (n_steps,)
        task : str, optional

        Returns
        -------
        array, shape (n_steps, n_robot)
            Equal to ``predict(t_query, task).robot.mean``.
        """
        t_query = check_phase_times(t_query, "t_query")
        k = self._task_index(task)
        model = self._models[k]
        n_h = model.n_human * model.n_basis
        if self.method == "grid":
            i = int(self._summary.map_index[k])
            mean_h = self._state.mean[k * self._bank.n_alpha + i]
            z = model.phase(t_query, self._bank.alphas[k, i])
        else:
            mean_h = self._state.mean[k, N_PHASE_STATES:]
            z = self._kalman_phase(k, t_query)
        mean_r = model.mean[n_h:] + model.robot_gain @ (mean_h - model.mean[:n_h])
        return self._basis(z) @ mean_r.reshape(model.n_robot, model.n_basis).T

    # --------------------------------------------------------------- history
    def history(self) -> FilterHistory:
        """Every sample and belief so far, as arrays (requires ``record=True``)."""
        if not self.record:
            raise ValueError(
                "Expected an OnlineFilter created with record=True to return a history"
            )
        names = self.library.names
        rows = self._records

        def column(get: Any) -> FloatArray:
            return np.array([[get(b, n) for n in names] for _, _, b in rows]).reshape(
                len(rows), len(names)
            )

        return FilterHistory(
            names=names,
            t=np.array([r[0] for r in rows]),
            y=np.array([r[1] for r in rows]).reshape(len(rows), self.n_human),
            probabilities=np.exp(
                np.array([b.log_probabilities for _, _, b in rows]).reshape(len(rows), len(names))
            ),
            alpha=column(lambda b, n: b.alpha[n].value),
            alpha_std=column(lambda b, n: b.alpha[n].std),
            phase=column(lambda b, n: b.phase[n].value),
            phase_std=column(lambda b, n: b.phase[n].std),
            method=self.method,
        )
