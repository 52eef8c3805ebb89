"""The mixture's state: every component of every task, stacked (immutable)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._core import reprs as _repr
from phasefilter._core.types import FloatArray, IntArray
from phasefilter.model.correlation import EvidenceCount


@dataclass(frozen=True, slots=True)
class MixtureState:
    """Every component of every task, stacked.

    Attributes
    ----------
    mean : array, shape (n_components, 2 + n_human * n_basis)
    cov : array, shape (n_components, 2 + n_human * n_basis, 2 + n_human * n_basis)
    log_weight : array, shape (n_components,)
        Log prior mass of the hypothesis plus its predictive log-likelihoods so far.
    task : array of int, shape (n_components,)
    rate_noise : array, shape (n_components,)
        The component's motion model (0: constant speed).
    t : float
    n_observed : int
    n_outliers : int
    timing_weight : array, shape (n_components,), optional
        Log prior mass plus the tempered evidence ``sum_j w_j log p(y_j | y_<j, c)``: the
        components' weights within their task when the residuals are correlated
        (:mod:`phasefilter.model.correlation`); None: ``log_weight``. The task's evidence
        is always ``log_weight``'s (with ``temper_tasks``: raised to the ``evidence`` power).
    t_seen : float
        Time of the latest sample with an observed component (``-inf``: none yet).
    onset : array, shape (n_components,), optional
        Each component's onset (s; ``inf``: a waiting component, held at rest). None: the
        fixed delays of ``onsets``, no latent onset.
    next_onset : float
        The next onset lattice point not yet passed (``inf``: none).
    evidence : EvidenceCount
        The samples taken and their timing weights: the power of the task evidence.
    """

    mean: FloatArray
    cov: FloatArray
    log_weight: FloatArray
    task: NDArray[np.intp]
    rate_noise: FloatArray
    t: float = 0.0
    n_observed: int = 0
    n_outliers: int = 0
    timing_weight: FloatArray | None = None
    t_seen: float = -np.inf
    onset: FloatArray | None = None
    next_onset: float = np.inf
    evidence: EvidenceCount = EvidenceCount()

    @property
    def waiting(self) -> NDArray[np.bool_] | None:
        """Which components are waiting (held at rest); None: no latent onset."""
        return None if self.onset is None else np.isinf(self.onset)

    @property
    def within(self) -> FloatArray:
        """The log weights that rank the components within their task."""
        return self.log_weight if self.timing_weight is None else self.timing_weight

    def __repr__(self) -> str:
        return _repr.state(self, "n_components")

    def take(self, keep: NDArray[np.bool_]) -> MixtureState:
        """The components where ``keep`` (shape (n_components,)) is true."""
        timing, onset = self.timing_weight, self.onset
        return dataclasses.replace(
            self,
            mean=self.mean[keep],
            cov=self.cov[keep],
            log_weight=self.log_weight[keep],
            task=self.task[keep],
            rate_noise=self.rate_noise[keep],
            timing_weight=None if timing is None else timing[keep],
            onset=None if onset is None else onset[keep],
        )

    def with_slots(self, new: Spawned, join_cov: bool = True) -> MixtureState:
        """The new slots' components appended, the waiting ones' mass reduced by theirs.

        ``join_cov=False`` leaves ``cov`` the old stack (the caller holds the new rows apart,
        as the mixture's sample step reads them: a copy of the whole stack saved).
        """
        stay = np.where(self.waiting, new.stay, 0.0)
        timing = self.timing_weight
        return dataclasses.replace(
            self,
            mean=np.concatenate([self.mean, new.mean]),
            cov=np.concatenate([self.cov, new.cov]) if join_cov else self.cov,
            log_weight=np.concatenate([self.log_weight + stay, new.log_weight]),
            task=np.concatenate([self.task, new.task]),
            rate_noise=np.concatenate([self.rate_noise, new.rate_noise]),
            timing_weight=None
            if timing is None
            else np.concatenate([timing + stay, new.timing_weight]),
            onset=np.concatenate([self.onset, new.onset]),
            next_onset=new.next_onset,
        )


@dataclass(frozen=True, slots=True)
class Spawned:
    """The components a spawn adds, and the waiting components' weight loss.

    Made by :func:`~phasefilter.inference.mixture.onsets.spawn`.

    Attributes
    ----------
    mean, cov, log_weight, timing_weight, task, rate_noise, onset
        The new components' rows (``timing_weight`` None when the mixture has none).
    source : array of int
        The waiting row each new component copies its weights from.
    stay : float
        Log mass each waiting component keeps: ``n_passed log(1 - h)``.
    next_onset : float
        The next lattice point not yet passed.
    """

    mean: FloatArray
    cov: FloatArray
    log_weight: FloatArray
    timing_weight: FloatArray | None
    task: IntArray
    rate_noise: FloatArray
    onset: FloatArray
    source: IntArray
    stay: float
    next_onset: float
