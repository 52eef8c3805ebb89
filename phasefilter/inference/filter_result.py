"""What an estimator run over a session keeps: every step's moments and beliefs.

:class:`FilterResult` is the output of :func:`phasefilter.filter_session` and the input of
:func:`phasefilter.smooth`. A Kalman filter's run also keeps each step's linearised
transition (``transition_jacobian``, ``process_noise``), so an extended Rauch-Tung-Striebel
pass runs over it (:meth:`FilterResult.rts`; filterpy's ``rts_smoother`` would propagate the
means linearly, wrong for this non-linear transition). Read as a
:class:`phasefilter.inference.task_posterior.TaskPosterior` it is the belief at its last
sample (equal to an :class:`phasefilter.OnlineFilter` fed the same samples).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.inference.task_posterior import Estimate, TaskPosterior
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel


@dataclass(frozen=True, slots=True)
class FilterResult(TaskPosterior):
    """Every step of an estimator run over a session (the input of a smoother).

    Step ``j`` is the sample at ``t[j]``: the *predicted* moments are the state at ``t[j]``
    before the sample, the *filtered* ones after it (the layout of filterpy's
    ``batch_filter`` output).

    Attributes
    ----------
    method : str
    names : tuple of str
        Task names.
    state_names : tuple of str
        The leading entries of the state vector; the human weights follow.
    t : array, shape (n_samples,)
    y : array, shape (n_samples, n_human)
    predicted_mean, filtered_mean : arrays, shape (n_samples, n_tasks, n_state)
    predicted_cov, filtered_cov : arrays, shape (n_samples, n_tasks, n_state, n_state), or None
        None when :func:`phasefilter.filter_session` kept no covariances (long sessions).
    log_evidence_increments : array, shape (n_samples, n_tasks)
        ``log p(y_j | y_1..j-1, task)``; their cumulative sum is each task's log evidence.
    log_probabilities : array, shape (n_samples, n_tasks)
        Normalised ``log p(task | y_1..j)``.
    phase_mean, phase_std, alpha_mean, alpha_std : arrays, shape (n_samples, n_tasks)
        Posterior moments of the phase at ``t[j]`` and of the temporal scaling.
    belief : Belief, optional
        The belief after the last sample; the posterior interface (``task``,
        ``phase(t)``, ``weight_posterior``, ``predict``, ...) reads it.
    transition_jacobian, process_noise : arrays, shape (n_samples, n_tasks, 2, 2), or None
        Kalman filter only: the Jacobian ``d(z, r)_j / d(z, r)_{j-1}`` of the prediction into
        step ``j`` (from the previous filtered mean; step 0's from the prior at t = 0) and
        the noise it added to the phase block; the weights' block is the identity without
        noise. None for estimators without a single linearised transition.
    """

    method: str
    names: tuple[str, ...]
    state_names: tuple[str, ...]
    t: FloatArray
    y: FloatArray
    predicted_mean: FloatArray
    predicted_cov: FloatArray | None
    filtered_mean: FloatArray
    filtered_cov: FloatArray | None
    log_evidence_increments: FloatArray
    log_probabilities: FloatArray
    phase_mean: FloatArray
    phase_std: FloatArray
    alpha_mean: FloatArray
    alpha_std: FloatArray
    belief: Any = field(default=None, repr=False, compare=False)
    transition_jacobian: FloatArray | None = field(default=None, repr=False)
    process_noise: FloatArray | None = field(default=None, repr=False)

    @property
    def n_samples(self) -> int:
        """Number of steps."""
        return int(self.t.shape[0])

    @property
    def log_evidence(self) -> dict[str, float]:
        """Each task's log evidence ``log p(samples | task)``, by task name.

        (The same type as on every other result; the per-step increments are
        ``log_evidence_increments``.)
        """
        total = self.log_evidence_increments.sum(axis=0)
        return {name: float(v) for name, v in zip(self.names, total, strict=True)}

    def __repr__(self) -> str:
        p = np.exp(self.log_probabilities[-1]) if self.n_samples else np.array([])
        final = ", ".join(f"{n}={v:.3g}" for n, v in zip(self.names, p, strict=True))
        return (
            f"FilterResult(method={self.method!r}, n_samples={self.n_samples}, "
            f"n_state={self.filtered_mean.shape[-1]}, final p: {final})"
        )

    def timing_path(self, k: int, duration: float) -> FloatArray:
        """Task ``k``'s filtered ``(z, log zdot)`` at every step, array shape (n_samples, 2).

        The estimator's own phase state where it has one (``state_names`` starting with
        ``phase, log_rate``); otherwise the constant-speed map of its alpha mean,
        ``z = alpha t / D_nom`` (``duration`` is ``D_nom``, s).
        """
        if self.state_names[:2] == ("phase", "log_rate"):
            return self.filtered_mean[:, k, :2].copy()
        rate = np.maximum(self.alpha_mean[:, k], 1e-9) / duration
        return np.stack([rate * self.t, np.log(rate)], axis=1)

    def rts(self, k: int = 0) -> tuple[FloatArray, FloatArray]:
        """A Rauch-Tung-Striebel pass over task ``k``'s steps (the extended RTS smoother).

        ``G_j = P_f[j] F~^T P_p[j+1]^-1`` with ``F~`` the step's Jacobian (the phase block of
        ``transition_jacobian``, the identity on the weights), ``m_s[j] = m_f[j] +
        G_j (m_s[j+1] - m_p[j+1])`` and ``P_s[j] = P_f[j] + G_j (P_s[j+1] - P_p[j+1]) G_j^T``,
        with the stored predicted moments (so the non-linear mean propagation and the
        log-rate variance cap are the filter's own).

        Returns
        -------
        mean : array, shape (n_samples, n_state)
        cov : array, shape (n_samples, n_state, n_state)

        Raises
        ------
        ValueError
            For a run without transitions (not the Kalman filter) or covariances.
        """
        if self.transition_jacobian is None or self.filtered_cov is None:
            raise ValueError(
                "Expected a Kalman filter run with covariances for an RTS pass "
                f"(filter_session(..., 'kalman')); this is a {self.method!r} run"
                + ("" if self.filtered_cov is not None else " without covariances")
            )
        m_f, P_f = self.filtered_mean[:, k], self.filtered_cov[:, k]
        m_p, P_p = self.predicted_mean[:, k], self.predicted_cov[:, k]
        mean, cov = m_f.copy(), P_f.copy()
        for j in range(self.n_samples - 2, -1, -1):
            cross = P_f[j].copy()  # P_f F~^T: only the phase columns change
            cross[:, :2] = P_f[j][:, :2] @ self.transition_jacobian[j + 1, k].T
            # a pseudo-inverse: a rank-deficient weight prior leaves P_p singular there
            gain = cross @ np.linalg.pinv(P_p[j + 1], rcond=1e-12, hermitian=True)
            mean[j] = m_f[j] + gain @ (mean[j + 1] - m_p[j + 1])
            cov[j] = P_f[j] + gain @ (cov[j + 1] - P_p[j + 1]) @ gain.T
            cov[j] = 0.5 * (cov[j] + cov[j].T)
        return mean, cov

    def final_human_weights(self, k: int) -> FloatArray:
        """Task ``k``'s human-weight mean after the last sample, shape (n_human * n_basis,)."""
        return self.filtered_mean[-1, k, len(self.state_names) :].copy()

    # ------------------------------------------------ the posterior interface
    def _final(self) -> Any:
        if self.belief is None:
            raise ValueError(
                "Expected a FilterResult from filter_session (it holds the final belief); "
                "this one was built without it"
            )
        return self.belief

    @property
    def _log_probs(self) -> FloatArray:
        return self._final().log_probabilities

    @property
    def _time(self) -> float:
        return self._final().t

    def _model(self, k: int) -> InteractionModel:
        return self._final()._model(k)

    def _phase_map(self, k: int) -> PhaseMap:
        return self._final()._phase_map(k)

    def _phase(self, k: int, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self._final()._phase(k, t)

    def _std_scale(self, k: int) -> float:
        return self._final()._std_scale(k)

    @property
    def alpha(self) -> dict[str, Estimate]:
        """Per task: mean and std of the temporal scaling alpha (the final belief's)."""
        return self._final().alpha

    def _weight_posterior(self, k: int, average: bool) -> WeightPosterior:
        return self._final()._weight_posterior(k, average)
