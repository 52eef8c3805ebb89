"""What a filter believes after a sample: the read-only :class:`Belief` snapshot."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.inference.protocol import Estimator
from phasefilter.inference.task_posterior import (
    Estimate,
    TaskPosterior,
    scaled_estimate,
    std_scale,
)
from phasefilter.model.phase_map import PhaseMap, log_normalize
from phasefilter.model.posterior import WeightPosterior
from phasefilter.model.promp import InteractionModel


class Belief(TaskPosterior):
    """What the filter believes after the latest sample (a read-only snapshot).

    A :class:`phasefilter.inference.task_posterior.TaskPosterior`: ``task``, ``probabilities``,
    ``alpha``, ``phase(t=None, task=None)``, ``phase_map``, ``weight_posterior``,
    ``predict`` and ``final_pose`` read the filter as it was after this sample, however many
    samples came later. The task probabilities are computed with the belief; the timing
    (phase maps, phase and alpha estimates) and the weights on first access, so a
    controller that reads only ``task`` or ``probabilities`` pays nothing for them.

    Attributes
    ----------
    t : float
        Time of the latest sample (s since onset); 0 before any sample.
    n_samples : int
        Samples received (including all-NaN ones).
    n_outliers : int
        Samples the estimator's outlier gate kept out (:mod:`phasefilter.inference.robust`).
    names : tuple of str
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(task | samples)``.
    method : str
    phase_maps : dict of str to PhaseMap
        Per task: the whole timing belief (``phase_maps[name].phase(t)`` at any time).
    alpha : dict of str to Estimate
        Per task: posterior mean and standard deviation of the temporal scaling alpha.
    map_alpha : dict of str to float
        Per task: the most probable alpha (the paper's ``alpha*`` for the grid).
    """

    __slots__ = (
        "t",
        "n_samples",
        "n_outliers",
        "names",
        "log_probabilities",
        "method",
        "_maps",
        "_timing",
        "_models",
        "_weights",
        "_moments",
        "_alphas",
        "_now",
    )

    def __init__(
        self,
        t: float,
        n_samples: int,
        names: tuple[str, ...],
        log_probabilities: FloatArray,
        method: str,
        phase_maps: dict[str, PhaseMap] | Callable[[], dict[str, PhaseMap]],
        models: tuple[InteractionModel, ...] | None = None,
        weights: Callable[[int, bool, bool], WeightPosterior] | None = None,
        n_outliers: int = 0,
        moments: Callable[[int, FloatArray], tuple[Any, ...]] | None = None,
        now: dict[int, tuple[Any, ...]] | None = None,
    ) -> None:
        log_probabilities = np.array(log_probabilities, dtype=np.float64)
        log_probabilities.setflags(write=False)
        for name, value in (
            ("t", float(t)),
            ("n_samples", int(n_samples)),
            ("n_outliers", int(n_outliers)),
            ("names", tuple(names)),
            ("log_probabilities", log_probabilities),
            ("method", method),
            ("_maps", phase_maps),
            ("_timing", None),
            ("_models", models),
            ("_weights", weights),
            ("_moments", moments),
            ("_alphas", None),
            ("_now", dict(now or {})),
        ):
            object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"A Belief is a snapshot; its {name!r} cannot be set")

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle (and copy) with the timing read, not the estimator state behind it.

        The weights are not carried over: an unpickled belief's ``weight_posterior`` and
        ``predict`` raise a ``ValueError``.
        """
        fields = (self.t, self.n_samples, self.names, self.log_probabilities, self.method)
        now = {k: self._moments_now(k) for k in range(len(self.names))} if self._moments else {}
        return (
            Belief,
            (*fields, self.phase_maps, self._models, None, self.n_outliers, None, now),
        )

    @classmethod
    def from_state(
        cls,
        estimator: Estimator,
        state: Any,
        names: tuple[str, ...],
        log_prior: FloatArray,
        n_samples: int,
    ) -> Belief:
        """Read the belief off an (immutable) estimator state; timing and weights read later."""
        log_probs = log_normalize(estimator.task_scores(state) + log_prior)
        return cls(
            state.t,
            n_samples,
            names,
            log_probs,
            estimator.name,
            lambda: {name: estimator.phase_map(state, k) for k, name in enumerate(names)},
            estimator.models,
            _weights_of(estimator, state),
            state.n_outliers,
            _moments_of(estimator, state),
        )

    def _timing_parts(self) -> tuple[Any, ...]:
        if self._timing is None:
            maps = self._maps() if callable(self._maps) else dict(self._maps)
            map_alpha = {name: pm.map_alpha for name, pm in maps.items()}
            object.__setattr__(self, "_timing", (maps, map_alpha))
            object.__setattr__(self, "_maps", maps)  # drop the reference to the state
        return self._timing

    @property
    def phase_maps(self) -> dict[str, PhaseMap]:
        """Per task: the whole timing belief."""
        return self._timing_parts()[0]

    @property
    def alpha(self) -> dict[str, Estimate]:
        """Per task: mean and std of the temporal scaling alpha."""
        if self._alphas is None:
            if self._moments is not None or len(self._now) == len(self.names):
                moments = [self._moments_now(k)[2:] for k in range(len(self.names))]
            else:
                moments = [pm.alpha() for pm in self.phase_maps.values()]
            alphas = {
                name: scaled_estimate(m, self._std_scale(k))
                for k, (name, m) in enumerate(zip(self.names, moments, strict=True))
            }
            object.__setattr__(self, "_alphas", alphas)
        return self._alphas

    def _alpha_of(self, k: int) -> Estimate:
        """Task ``k``'s entry of :attr:`alpha`, computed alone (the other tasks' are not)."""
        if self._alphas is not None:
            return self._alphas[self.names[k]]
        if self._moments is not None or k in self._now:
            moments = self._moments_now(k)[2:]
        else:
            moments = self._phase_map(k).alpha()
        return scaled_estimate(moments, self._std_scale(k))

    @property
    def map_alpha(self) -> dict[str, float]:
        """Per task: the most probable alpha."""
        return self._timing_parts()[1]

    def _moments_now(self, k: int) -> tuple[Any, ...]:
        """Task ``k``'s timing moments at the belief's own time (computed once)."""
        if k not in self._now:
            self._now[k] = self._moments(k, np.array([self.t]))
        return self._now[k]

    def _phase(self, k: int, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        now = t.shape == (1,) and t[0] == self.t
        if self._moments is not None or (now and k in self._now):
            mean, std = (self._moments_now(k) if now else self._moments(k, t))[:2]
            return np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)
        return super()._phase(k, t)

    def _phase_map(self, k: int) -> PhaseMap:
        return self.phase_maps[self.names[k]]

    def _std_scale(self, k: int) -> float:
        return 1.0 if self._models is None else std_scale(self._models[k], self.method)

    def _model(self, k: int) -> InteractionModel:
        if self._models is None:
            raise ValueError("Expected a Belief with its task models (from a filter)")
        return self._models[k]

    def _weight_posterior(self, k: int, average: bool, components: bool = True) -> WeightPosterior:
        if self._weights is None:
            raise ValueError(
                "Expected a Belief read from a filter for weights and predictions; this one "
                "was copied or unpickled and keeps only its task and timing"
            )
        return self._weights(k, average, components)

    def _weight_moments(self, k: int, average: bool) -> WeightPosterior:
        """The estimator's moment-matched weights (no per-component covariances)."""
        return self._weight_posterior(k, average, False)

    def __repr__(self) -> str:
        best = self.task
        p = np.exp(self.log_probabilities.max())
        outliers = f", n_outliers={self.n_outliers}" if self.n_outliers else ""
        return (
            f"Belief(t={self.t:.4g} s, n_samples={self.n_samples}{outliers}, task={best!r} "
            f"(p={p:.3g}), phase={self.phase()!r}, alpha={self.alpha[best]!r}, "
            f"method={self.method!r})"
        )


@functools.cache
def _takes_components(kind: type) -> bool:
    """Whether an estimator class's ``weight_posterior`` has the ``components`` argument.

    An estimator registered before it existed (a user's own) gets the full posterior.
    """
    return "components" in inspect.signature(kind.weight_posterior).parameters


def _moments_of(estimator: Estimator, state: Any) -> Callable[..., tuple[Any, ...]] | None:
    """``(k, t) -> (phase mean, phase std, alpha mean, alpha std)`` read off ``state``.

    Only for an estimator that computes them without its phase map (``timing_moments``);
    None for the others. At the state's own time they come from the estimator's
    ``timing_moments_now`` where it has one (every task in one pass, on first use).
    """
    moments = getattr(estimator, "timing_moments", None)
    if moments is None:
        return None
    every_task = getattr(estimator, "timing_moments_now", None)
    now: list[tuple[Any, ...] | None] = []

    def of(k: int, t: FloatArray) -> tuple[Any, ...]:
        if every_task is not None and t.shape == (1,) and t[0] == state.t:
            if not now:  # all the tasks' at once: a belief's table reads them all
                now.extend(every_task(state))
            if now[k] is not None:
                return now[k]
        return moments(state, k, t)

    return of


def _weights_of(estimator: Estimator, state: Any) -> Callable[..., WeightPosterior]:
    """``(k, average, components=True) -> WeightPosterior`` read off ``state``."""

    def weights(k: int, average: bool, components: bool = True) -> WeightPosterior:
        if components or not _takes_components(type(estimator)):
            return estimator.weight_posterior(state, k, average)
        return estimator.weight_posterior(state, k, average, components=False)

    return weights
