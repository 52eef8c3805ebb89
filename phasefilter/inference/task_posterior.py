"""The one interface of every result a user reads: task, phase, speed, weights, prediction.

:class:`TaskPosterior` is what a :class:`phasefilter.Belief` (the online filter after a
sample), a :class:`phasefilter.Recognition` (the paper's batch recognition), a
:class:`phasefilter.FilterResult` (an estimator run over a session, at its last sample) and
a :class:`phasefilter.SmoothResult` (a smoothed session) have in common:

- ``task``, ``probabilities``: the most probable task and ``p(task | samples)``;
- ``alpha``: per task the mean and std of the temporal scaling (:class:`Estimate`);
- ``phase(t=None, task=None)``: mean and std of the phase at ``t`` (default: the time of the
  latest sample);
- ``phase_map(task=None)``: the whole timing belief;
- ``weight_posterior(task=None, average=True)``, ``predict(t, task=None, average=True)``,
  ``final_pose(task=None, average=True)``: weights and trajectories given the samples.

``average=True`` (everywhere the default) integrates the timing uncertainty, so bands widen
when the timing is uncertain; ``average=False`` uses the most probable timing only (the
paper's plug-in of ``alpha*``). A subclass has ``names`` and, by default, ``log_probabilities``
(n_tasks,) and ``t`` (float), and supplies ``_model(k)``, ``_phase_map(k)`` and
``_weight_posterior(k, average)``; ``_predict`` and ``_phase`` may be overridden where a
result reads each time at its own anchor (the smoother).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core import reprs as _repr
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_phase_times
from phasefilter.model.phase_map import PhaseMap
from phasefilter.model.posterior import TrajectoryDistribution, WeightPosterior
from phasefilter.model.promp import InteractionModel

#: The default of every ``average=`` argument: integrate the timing uncertainty.
DEFAULT_AVERAGE = True


def std_scale(model: InteractionModel, method: str) -> float:
    """The factor estimator ``method``'s phase and alpha stds are widened by (>= 1).

    ``model.info["phase_std_scale"][method]``, learnt from held-out phases by
    ``TaskLibrary.fit(noise_time="forecast")`` for the default estimator
    (:mod:`phasefilter.training.forecast_time`); 1 for every other model and estimator.
    """
    scales = model.info.get("phase_std_scale") or {}
    return float(scales.get(method, 1.0))


def scaled_estimate(moments: tuple[float, float], scale: float) -> Estimate:
    """``Estimate(mean, scale * std)`` of a (mean, std) pair, as floats."""
    return Estimate(float(moments[0]), scale * float(moments[1]))


class Estimate(NamedTuple):
    """A posterior mean and standard deviation (floats, or arrays over query times)."""

    value: Any
    std: Any

    def __repr__(self) -> str:
        if np.ndim(self.value):
            return f"Estimate(value={_repr.array(self.value)}, std={_repr.array(self.std)})"
        return f"Estimate({_repr.estimate(self.value, self.std)})"

    def __str__(self) -> str:
        if np.ndim(self.value):
            return repr(self)
        return _repr.estimate(self.value, self.std)


class TaskPosterior:
    """Mixin: the shared reading of a posterior over task, timing and weights.

    See the module docstring for what a subclass provides.
    """

    __slots__ = ()

    names: tuple[str, ...]

    # ------------------------------------------------------------- the hooks
    @property
    def _log_probs(self) -> FloatArray:
        """Normalised ``log p(task | samples)``, shape (n_tasks,)."""
        return self.log_probabilities  # type: ignore[attr-defined]

    @property
    def _time(self) -> float:
        """The time the posterior describes (s since onset): its latest sample's."""
        return float(self.t)  # type: ignore[attr-defined]

    def _model(self, k: int) -> InteractionModel:
        raise NotImplementedError

    def _phase_map(self, k: int) -> PhaseMap:
        raise NotImplementedError

    def _weight_posterior(self, k: int, average: bool) -> WeightPosterior:
        raise NotImplementedError

    def _weight_moments(self, k: int, average: bool) -> WeightPosterior:
        """The weights' overall mean and covariance (a subclass may skip the components)."""
        return self._weight_posterior(k, average)

    def _predict(self, k: int, t: FloatArray, average: bool, **kwargs: Any) -> Any:
        return self._model(k).predict(t, self._weight_posterior(k, average), **kwargs)

    # ------------------------------------------------------------------ task
    def index(self, task: str | None = None) -> int:
        """Position of ``task`` (default the most probable); ``ValueError`` if unknown."""
        if task is None:
            return int(np.argmax(self._log_probs))
        if task not in self.names:
            raise ValueError(f"Unknown task {task!r}; expected one of {list(self.names)}")
        return self.names.index(task)

    @property
    def task(self) -> str:
        """The most probable task."""
        return self.names[self.index()]

    @property
    def probabilities(self) -> dict[str, float]:
        """Task name to probability (sums to one)."""
        return dict(zip(self.names, np.exp(self._log_probs).tolist(), strict=True))

    # ---------------------------------------------------------------- timing
    def phase_map(self, task: str | None = None) -> PhaseMap:
        """The timing belief of ``task`` (default the most probable)."""
        return self._phase_map(self.index(task))

    @property
    def phase_maps(self) -> dict[str, PhaseMap]:
        """Per task: the whole timing belief."""
        return {name: self._phase_map(k) for k, name in enumerate(self.names)}

    @property
    def alpha(self) -> dict[str, Estimate]:
        """Per task: mean and std of the temporal scaling alpha."""
        return {
            n: scaled_estimate(pm.alpha(), self._std_scale(k))
            for k, (n, pm) in enumerate(self.phase_maps.items())
        }

    @property
    def map_alpha(self) -> dict[str, float]:
        """Per task: the most probable alpha (the paper's ``alpha*`` for the grid)."""
        return {name: pm.map_alpha for name, pm in self.phase_maps.items()}

    def phase(self, t: ArrayLike | None = None, task: str | None = None) -> Estimate:
        """Mean and std of the phase (clipped to [0, 1]) of ``task`` at ``t``.

        Parameters
        ----------
        t : float or array_like, shape (n_t,), optional
            Seconds since onset; default the time of the latest sample.
        task : str, optional
            Default the most probable.

        Returns
        -------
        Estimate
            Floats for a scalar ``t``, arrays shape (n_t,) otherwise.
        """
        k = self.index(task)
        scalar = t is None or np.ndim(t) == 0
        times = check_phase_times(np.atleast_1d(self._time if t is None else t), "t")
        mean, std = self._phase(k, times)
        std = std * self._std_scale(k)
        if scalar:
            return Estimate(float(mean[0]), float(std[0]))
        return Estimate(mean, std)

    def _std_scale(self, k: int) -> float:
        """Factor of task ``k``'s reported phase and alpha stds: 1, the estimate's own."""
        return 1.0

    def _phase(self, k: int, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        mean, std = self._phase_map(k).phase(t)
        return np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)

    # ------------------------------------------------------ weights, motion
    def weight_posterior(
        self, task: str | None = None, average: bool = DEFAULT_AVERAGE
    ) -> WeightPosterior:
        """Weight posterior of ``task`` (default the most probable) with its timing.

        Parameters
        ----------
        task : str, optional
        average : bool
            True: a mixture over the whole timing belief, so that
            ``model.predict(t, posterior)`` equals :meth:`predict`. False: at the most
            probable timing only (grid: the MAP alpha, the paper's plug-in).
        """
        return self._weight_posterior(self.index(task), bool(average))

    def predict(
        self,
        t: ArrayLike,
        task: str | None = None,
        *,
        average: bool = DEFAULT_AVERAGE,
        full_cov: bool = False,
        include_noise: bool = False,
        min_weight: float = 1e-6,
    ) -> TrajectoryDistribution:
        """Conditioned trajectory distribution of ``task`` (default the most probable).

        Parameters
        ----------
        t : array_like, shape (n_steps,)
            Seconds since onset.
        task : str, optional
        average : bool
            As in :meth:`weight_posterior`.
        full_cov, include_noise, min_weight :
            As in :meth:`phasefilter.InteractionProMP.predict`.
        """
        t = check_phase_times(t, "t")
        k = self.index(task)
        return self._predict(
            k,
            t,
            bool(average),
            full_cov=full_cov,
            include_noise=include_noise,
            min_weight=min_weight,
        )

    def final_pose(
        self, task: str | None = None, *, average: bool = DEFAULT_AVERAGE, **kwargs: bool
    ) -> TrajectoryDistribution:
        """Distribution of every DoF at the end of the movement (phase 1), one step.

        Independent of the timing (every time map reaches phase 1); e.g.
        ``posterior.final_pose().robot.mean[0]`` is the robot's final joint mean. ``kwargs``
        as in :meth:`phasefilter.InteractionProMP.predict_phase`.
        """
        k = self.index(task)
        return self._model(k).final_pose(self._weight_moments(k, bool(average)), **kwargs)
