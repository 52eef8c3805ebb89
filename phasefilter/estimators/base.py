"""The protocol every estimator implements, its registry, and per-step filter results.

An estimator is a stateless object built once from a task library (its static settings,
e.g. the stacked alpha grids) whose methods are pure functions of an immutable state:
``update(state, t, y)`` returns a new state, and the per-task beliefs (log evidence, phase
map, weight posterior) are read off a state. :class:`phasefilter.OnlineFilter` holds the
current state and never asks which estimator it drives; :func:`phasefilter.filter_session`
runs one over a recorded session. Adding an estimator means one new class registered with
:func:`register`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from phasefilter.phase import PhaseMap
from phasefilter.promp import InteractionProMP, WeightPosterior

FloatArray = NDArray[np.float64]


@runtime_checkable
class EstimatorState(Protocol):
    """What every estimator state has: its time and how much it has seen."""

    t: float
    n_observed: int


@runtime_checkable
class Estimator(Protocol):
    """One recursive estimator of task, phase and weights over a bank of task models.

    Attributes
    ----------
    name : str
        Registry name (``OnlineFilter(library, method=name)``).
    models : tuple of InteractionProMP
        The task models in library order (they share one basis).
    state_names : tuple of str
        Names of the leading (non-weight) entries of :meth:`moments`' state vector.
    option_names : tuple of str
        The keyword options the constructor takes (after the models).
    """

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    option_names: ClassVar[tuple[str, ...]]
    models: tuple[InteractionProMP, ...]

    def init(self) -> Any:
        """The prior state at ``t = 0``."""
        ...

    def predict(self, state: Any, t: float) -> Any:
        """The state propagated to time ``t >= state.t`` without a sample."""
        ...

    def update(self, state: Any, t: float, y: FloatArray, spare: Any = None) -> Any:
        """Predict to ``t`` and take the sample ``y`` (shape (n_human,), NaN = occluded).

        ``spare`` is an older state whose arrays the estimator may overwrite (no
        allocation per sample); the input ``state`` is never modified.
        """
        ...

    def log_evidence(self, state: Any) -> FloatArray:
        """``log p(y_1..j | task k)`` of every task, array shape (n_tasks,)."""
        ...

    def task_scores(self, state: Any) -> FloatArray:
        """Scores whose softmax with the task prior is the task posterior, shape (n_tasks,)."""
        ...

    def phase_map(self, state: Any, k: int) -> PhaseMap:
        """The phase map of task ``k``.

        May be called long after later updates (a :class:`phasefilter.Belief` reads it on
        first access), so it must read only parts of ``state`` that :meth:`update` never
        recycles (the grid recycles the weight means and covariances through ``spare``).
        """
        ...

    def weight_posterior(self, state: Any, k: int, average: bool = True) -> WeightPosterior:
        """Full weight posterior of task ``k`` (robot blocks recovered exactly).

        ``average=True``: with the whole timing belief (a mixture over the phase map's
        components); ``False``: at the most probable timing only (the paper's plug-in).
        """
        ...

    def robot_mean(self, state: Any, k: int, t: FloatArray, average: bool = True) -> FloatArray:
        """``weight_posterior(...)``'s robot mean trajectory at ``t``, shape (n_t, n_robot)."""
        ...

    def moments(self, state: Any) -> tuple[FloatArray, FloatArray]:
        """Per-task Gaussian summary of the state: mean (n_tasks, n) and cov (n_tasks, n, n).

        The state vector is ``state_names`` followed by the human weights.
        """
        ...


_REGISTRY: dict[str, Any] = {}


def register(cls: type) -> type:
    """Class decorator: make ``cls`` available under ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def estimator_names() -> tuple[str, ...]:
    """Names of the registered estimators."""
    return tuple(_REGISTRY)


def make_estimator(method: str, models: tuple[InteractionProMP, ...], **options: Any) -> Estimator:
    """Build the estimator registered as ``method`` for ``models``.

    Raises
    ------
    ValueError
        Unknown method, or models that do not share one basis.
    TypeError
        An option the estimator does not take.
    """
    if method not in _REGISTRY:
        raise ValueError(f"Expected method to be one of {list(_REGISTRY)}, got {method!r}")
    check_same_basis(models)
    cls = _REGISTRY[method]
    unknown = sorted(set(options) - set(cls.option_names))
    if unknown:
        raise TypeError(
            f"The {method!r} estimator takes the options {list(cls.option_names)}, got {unknown}"
        )
    return cls(models, **options)


def check_same_basis(models: tuple[InteractionProMP, ...]) -> None:
    """``ValueError`` unless every model has the same basis (n_basis, width, outside)."""
    bases = {model.basis for model in models}
    if len(bases) != 1:
        raise ValueError(
            "Expected every task model with the same basis (n_basis, width, outside), got "
            f"{sorted(map(repr, bases))}; fit them with the same n_basis"
        )


def stack_human_priors(
    models: tuple[InteractionProMP, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Each task's human-block prior, noise and duration, stacked.

    Returns
    -------
    mean : array, shape (n_tasks, n_human * n_basis)
    cov : array, shape (n_tasks, n_human * n_basis, n_human * n_basis)
    noise_var : array, shape (n_tasks, n_human)
    duration : array, shape (n_tasks,)
    """
    n_h = models[0].n_human * models[0].n_basis
    return (
        np.stack([m.mean[:n_h] for m in models]),
        np.stack([m.cov[:n_h, :n_h] for m in models]),
        np.stack([m.noise_var[: m.n_human] for m in models]),
        np.array([m.duration for m in models]),
    )


@dataclass(frozen=True, slots=True)
class FilterResult:
    """Every step of an estimator run over a session (the input of a smoother).

    Step ``j`` is the sample at ``t[j]``: the *predicted* moments are the state at ``t[j]``
    before the sample, the *filtered* ones after it (as filterpy's ``batch_filter`` output
    is ``rts_smoother``'s input).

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

    @property
    def n_samples(self) -> int:
        """Number of steps."""
        return int(self.t.shape[0])

    @property
    def log_evidence(self) -> FloatArray:
        """Each task's total log evidence, array shape (n_tasks,)."""
        return self.log_evidence_increments.sum(axis=0)

    def __repr__(self) -> str:
        p = np.exp(self.log_probabilities[-1]) if self.n_samples else np.array([])
        final = ", ".join(f"{n}={v:.3g}" for n, v in zip(self.names, p, strict=True))
        return (
            f"FilterResult(method={self.method!r}, n_samples={self.n_samples}, "
            f"n_state={self.filtered_mean.shape[-1]}, final p: {final})"
        )


def options_of(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """The options whose value is not None (None means "the estimator's default")."""
    return {key: value for key, value in mapping.items() if value is not None}


def mixture_robot_mean(weights: FloatArray, psi: FloatArray, blocks: FloatArray) -> FloatArray:
    """``sum_c weights_c psi_c(t) blocks_c^T``: a mixture's robot mean, shape (n_t, n_robot).

    Parameters
    ----------
    weights : array, shape (C,)
    psi : array, shape (C, n_t, N)
        Each component's bases at the query times.
    blocks : array, shape (C, n_robot, N)
        Each component's robot weight means.

    One matrix product over the (component, basis) pairs.
    """
    C, n_t, N = psi.shape
    weighted = psi * weights[:, None, None]
    lhs = weighted.transpose(1, 0, 2).reshape(n_t, C * N)
    return lhs @ blocks.transpose(0, 2, 1).reshape(C * N, -1)
