"""The protocol every estimator implements and its registry (the only list of estimators).

An estimator is a stateless object built once from a task library (its static settings,
e.g. the stacked alpha grids) whose methods are pure functions of an immutable state:
``update(state, t, y)`` returns a new state, and the per-task beliefs (log evidence, phase
map, weight posterior) are read off a state. :class:`phasefilter.OnlineFilter` holds the
current state and never asks which estimator it drives; :func:`phasefilter.filter_session`
runs one over a recorded session. Adding an estimator means one new class registered with
:func:`register`, in a module that :mod:`phasefilter.inference` imports: the command line, the
experiments and the protocol tests (``tests/inference/test_protocol.py``) read the registry,
and the smoother starts from any estimator's :class:`phasefilter.FilterResult`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from phasefilter._core.deprecation import renamed_method
from phasefilter._core.types import FloatArray

if TYPE_CHECKING:
    from phasefilter.model.phase_map import PhaseMap
    from phasefilter.model.posterior import WeightPosterior
    from phasefilter.model.promp import InteractionModel


@runtime_checkable
class EstimatorState(Protocol):
    """What every estimator state has: its time, how much it has seen and kept out."""

    t: float
    n_observed: int
    n_outliers: int


@runtime_checkable
class Estimator(Protocol):
    """One recursive estimator of task, phase and weights over a bank of task models.

    Attributes
    ----------
    name : str
        Registry name (``OnlineFilter(library, method=name)``).
    models : tuple of InteractionModel
        The task models in library order (they share one basis).
    state_names : tuple of str
        Names of the leading (non-weight) entries of :meth:`moments`' state vector.
    option_names : tuple of str
        The keyword options the constructor takes (after the models).
    """

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    option_names: ClassVar[tuple[str, ...]]
    models: tuple[InteractionModel, ...]

    def init(self) -> Any:
        """The prior state at ``t = 0``."""
        ...

    def propagate(self, state: Any, t: float) -> Any:
        """The time update: the state propagated to time ``t >= state.t`` without a sample.

        (``predict`` is kept for the forecast of a trajectory, on every result.)
        """
        ...

    def update(self, state: Any, t: float, y: FloatArray) -> Any:
        """Propagate to ``t`` and take the sample ``y`` (shape (n_human,), NaN = occluded).

        Returns a new state; the input ``state`` is never modified, so every state handed
        out (and every belief read off it) stays valid.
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
        first access); states are immutable, so it reads the state as it was.
        """
        ...

    def weight_posterior(
        self, state: Any, k: int, average: bool = True, components: bool = True
    ) -> WeightPosterior:
        """Full weight posterior of task ``k`` (robot blocks recovered exactly).

        ``average=True``: with the whole timing belief (a mixture over the phase map's
        components); ``False``: at the most probable timing only (the paper's plug-in).
        ``components=False``: only its moment-matched Gaussian, without per-component
        moments (what a final pose needs; cheaper).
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

#: The estimator of every entry point that takes a ``method`` (OnlineFilter, filter_session).
DEFAULT_METHOD = "mixture"


class DeprecatedPredict:
    """Mixin: the estimators' old name of the time update, ``predict``, warns and propagates."""

    #: ``predict(state, t)``: deprecated name of :meth:`Estimator.propagate` (``predict`` is
    #: the forecast of a trajectory on every result).
    predict = renamed_method("propagate", "predict")


def register(cls: type) -> type:
    """Class decorator: make ``cls`` available under ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def estimator_names() -> tuple[str, ...]:
    """Names of the registered estimators."""
    return tuple(_REGISTRY)


def make_estimator(method: str, models: tuple[InteractionModel, ...], **options: Any) -> Estimator:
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


def check_same_basis(models: tuple[InteractionModel, ...]) -> None:
    """``ValueError`` unless every model has the same basis (n_basis, width, outside)."""
    bases = {model.basis for model in models}
    if len(bases) != 1:
        raise ValueError(
            "Expected every task model with the same basis (n_basis, width, outside), got "
            f"{sorted(map(repr, bases))}; fit them with the same n_basis"
        )


def stack_human_priors(
    models: tuple[InteractionModel, ...],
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


def options_of(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """The options whose value is not None (None means "the estimator's default")."""
    return {key: value for key, value in mapping.items() if value is not None}
