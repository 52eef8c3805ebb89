"""Runs over recorded samples: the paper's batch recognition and an estimator over a session.

- :meth:`phasefilter.TaskLibrary.recognize`: the alpha grid of every task on all samples at
  once (SPEC sections 5-6), a :class:`Recognition` (its pieces are here);
- :func:`filter_session`: a registered estimator over a recorded session keeping every step,
  a :class:`phasefilter.FilterResult` (the input of :func:`phasefilter.smooth`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasefilter._core.deprecation import renamed_method
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_magnitude
from phasefilter.inference.belief import Belief
from phasefilter.inference.filter_result import FilterResult
from phasefilter.inference.grid.posterior import (
    AlphaPosterior,
    grid_weight_posterior,
    rule_scores,
)
from phasefilter.inference.protocol import DEFAULT_METHOD, make_estimator
from phasefilter.inference.task_posterior import TaskPosterior
from phasefilter.io.session import Session
from phasefilter.model.library import TaskModels, check_time_base
from phasefilter.model.phase_map import PhaseMap, log_normalize
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel


def task_log_scores(
    posteriors: Sequence[AlphaPosterior], log_prior: FloatArray, rule: str, power: float = 1.0
) -> FloatArray:
    """Normalised ``log p(k | y*)`` from per-task alpha posteriors (see :func:`rule_scores`).

    ``power``: the evidence power of the samples
    (:func:`phasefilter.model.correlation.evidence_power`; 1: the full likelihood).
    """
    scores = rule_scores(
        rule,
        np.array([post.map_log_likelihood for post in posteriors]),
        np.array([post.log_evidence for post in posteriors]),
    )
    return log_normalize(power * scores + log_prior)


@dataclass(frozen=True, slots=True)
class Recognition(TaskPosterior):
    """Result of :func:`recognize`: a :class:`phasefilter.inference.task_posterior.TaskPosterior`.

    Attributes
    ----------
    names : tuple of str
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(k | y*)`` in the order of ``names``.
    posteriors : tuple of AlphaPosterior
        Alpha posterior of each task on its grid.
    rule : str
    library : TaskModels
    t_obs : array, shape (n_samples,)
    y_obs : array, shape (n_samples, n_human)
    """

    names: tuple[str, ...]
    log_probabilities: FloatArray
    posteriors: tuple[AlphaPosterior, ...]
    rule: str
    library: TaskModels
    t_obs: FloatArray
    y_obs: FloatArray

    def __repr__(self) -> str:
        probs = ", ".join(f"{n!r}: {p:.3g}" for n, p in self.probabilities.items())
        return (
            f"Recognition(task={self.task!r}, probabilities={{{probs}}}, "
            f"n_samples={self.n_samples}, rule={self.rule!r})"
        )

    @property
    def t(self) -> float:
        """Time of the latest sample (s since onset); 0 without samples."""
        return float(self.t_obs.max()) if self.t_obs.size else 0.0

    @property
    def n_samples(self) -> int:
        """Samples given (rows of ``y_obs``, including all-NaN ones)."""
        return int(self.t_obs.size)

    @property
    def log_evidence(self) -> dict[str, float]:
        """Each task's log evidence ``log p(samples | task)`` on its alpha grid, by task name."""
        return {
            name: float(post.log_evidence)
            for name, post in zip(self.names, self.posteriors, strict=True)
        }

    @property
    def map_alpha(self) -> dict[str, float]:
        """Task name to the MAP grid value ``alpha*_k`` (the paper's plug-in)."""
        return {
            name: post.map_alpha for name, post in zip(self.names, self.posteriors, strict=True)
        }

    def alpha_posterior(self, task: str | None = None) -> AlphaPosterior:
        """The grid's alpha posterior of ``task`` (default the most probable)."""
        return self.posteriors[self.index(task)]

    #: The former name of :meth:`alpha_posterior` (it is a posterior over alpha), with a warning.
    phase_posterior = renamed_method("alpha_posterior", "phase_posterior")

    def _model(self, k: int) -> InteractionModel:
        return self.library[self.names[k]]

    def _phase_map(self, k: int) -> PhaseMap:
        return self.posteriors[k].phase_map(self._model(k).duration)[0]

    def _weight_posterior(self, k: int, average: bool) -> WeightPosterior:
        model, post = self._model(k), self.posteriors[k]

        def weights_at(i: int) -> tuple[FloatArray, FloatArray]:
            return model.human_posterior(self.t_obs, self.y_obs, float(post.alphas[i]))

        return grid_weight_posterior(model, post, weights_at, average)


#: Largest per-step covariance storage :func:`filter_session` keeps by default (bytes).
MAX_COV_BYTES = 2**30


def check_session(library: TaskModels, session: Session) -> None:
    """Refuse a session the library's estimators cannot take (types, DoFs, times < 0)."""
    if not isinstance(library, TaskModels):
        raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
    if not isinstance(session, Session):
        raise TypeError(f"Expected session as a Session, got {type(session).__name__}")
    if session.n_human != library.n_human:
        raise ValueError(
            f"Expected a session with {library.n_human} human DoFs (the library's), got "
            f"{session.n_human}"
        )
    if session.n_samples and session.t[0] < 0:
        raise ValueError(f"Expected session times >= 0 (since onset), got {session.t[0]:.6g}")
    check_magnitude(session.y, "session.y")
    check_time_base(library, session.t, stacklevel=4)


def filter_session(
    library: TaskModels,
    session: Session,
    method: str = DEFAULT_METHOD,
    *,
    progress: bool = False,
    keep_cov: bool | None = None,
    **options: Any,
) -> FilterResult:
    """Run an estimator over a recorded session and keep every step.

    Parameters
    ----------
    library : TaskModels
    session : Session
        Samples in time order; ``session.t`` is seconds since onset.
    method : str
        A registered estimator (as in :class:`OnlineFilter`).
    progress : bool
        Show a progress bar (tqdm).
    keep_cov : bool, optional
        Keep the state covariance of every step (``predicted_cov``, ``filtered_cov``).
        Default: when they take at most ``MAX_COV_BYTES`` (1 GiB); a longer session keeps
        none (they are None) and warns, so a 10^5-sample session does not exhaust memory.
    **options
        The estimator's settings (as in :class:`OnlineFilter`).

    Returns
    -------
    FilterResult
        Predicted and filtered moments and log-evidence increments of every step; equal
        to feeding the samples one by one to an :class:`OnlineFilter`.
    """
    check_session(library, session)
    models = tuple(library[name] for name in library.names)
    est = make_estimator(method, models, **options)
    state = est.init()
    n, K = session.n_samples, len(models)
    mean0, _ = est.moments(state)
    shape = (n, K, mean0.shape[1])
    cov_bytes = 2 * n * K * mean0.shape[1] ** 2 * 8
    if keep_cov is not None and not isinstance(keep_cov, bool):
        raise TypeError(f"Expected keep_cov as True, False or None, got {keep_cov!r}")
    if keep_cov is None:
        keep_cov = cov_bytes <= MAX_COV_BYTES
        if not keep_cov:
            warnings.warn(
                f"filter_session keeps no per-step covariances: they would take "
                f"{cov_bytes / 2**30:.1f} GiB for {n} samples; pass keep_cov=True to keep them",
                UserWarning,
                stacklevel=2,
            )
    n_state = mean0.shape[1]
    means = {key: np.empty(shape) for key in ("predicted_mean", "filtered_mean")}
    covs = {
        key: np.empty(shape + (n_state,)) if keep_cov else None
        for key in ("predicted_cov", "filtered_cov")
    }
    stats = {key: np.empty((n, K)) for key in ("inc", "logp", "z", "z_std", "a", "a_std")}
    linearised = getattr(est, "linearised_transition", None)  # a Kalman filter's, for RTS
    steps_F = np.empty((n, K, 2, 2)) if linearised else None
    steps_Q = np.empty((n, K, 2, 2)) if linearised else None
    evidence = est.log_evidence(state)
    steps = range(n)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="filtering", unit="sample")
    for j in steps:
        t = float(session.t[j])
        if linearised:
            steps_F[j], steps_Q[j] = linearised(state, t)
        state = est.propagate(state, t)
        for when in ("predicted", "filtered"):
            if when == "filtered":
                state = est.update(state, t, session.y[j])
            mean, cov = est.moments(state)
            means[f"{when}_mean"][j] = mean
            if keep_cov:
                covs[f"{when}_cov"][j] = cov
        new_evidence = est.log_evidence(state)
        stats["inc"][j], evidence = new_evidence - evidence, new_evidence
        stats["logp"][j] = log_normalize(est.task_scores(state) + library.log_prior)
        for k in range(K):
            pm = est.phase_map(state, k)
            stats["z"][j, k], stats["z_std"][j, k] = pm.phase(t)
            stats["a"][j, k], stats["a_std"][j, k] = pm.alpha()
    return FilterResult(
        method=est.name,
        names=library.names,
        state_names=est.state_names,
        t=np.array(session.t),
        y=np.array(session.y),
        **means,
        **covs,
        log_evidence_increments=stats["inc"],
        log_probabilities=stats["logp"],
        phase_mean=stats["z"],
        phase_std=stats["z_std"],
        alpha_mean=stats["a"],
        alpha_std=stats["a_std"],
        belief=Belief.from_state(est, state, library.names, library.log_prior, n),
        transition_jacobian=steps_F,
        process_noise=steps_Q,
    )
