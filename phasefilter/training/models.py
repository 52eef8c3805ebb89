"""The classes a user fits: :class:`InteractionProMP` and :class:`TaskLibrary`.

Each is the learnt model of :mod:`phasefilter.model` (data and maths, which the estimators
read) with the methods that reach this layer or the one below it: ``fit`` (the regression
of :mod:`phasefilter.training.fitting` and the held-out choices, which run an estimator on
held-out demonstrations) and :meth:`TaskLibrary.recognize` (batch recognition). Placing
them here, above :mod:`phasefilter.inference`, keeps every import pointing down.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.validation import check_bool, check_observations, check_scalar
from phasefilter.inference.grid import posterior as grid
from phasefilter.inference.run import Recognition, task_log_scores
from phasefilter.model.correlation import DEFAULT_TEMPER_TASKS, evidence_power, task_evidence_time
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.library import TaskModels, check_time_base, warn_if_out_of_range
from phasefilter.model.onset import default_threshold, noise_robust_threshold, trim_to_onset
from phasefilter.model.promp import InteractionModel
from phasefilter.training.fitting import fit_arguments
from phasefilter.training.forecast_time import heldout_forecast_time
from phasefilter.training.task_time import heldout_task_time

_FIT_POSITIONAL = ("cls", "demos", "n_basis")


class InteractionProMP(InteractionModel):
    """Joint Gaussian over the basis weights of human and robot DoFs (one task).

    Build it with :meth:`fit`; everything else (conditioning, prediction, files) is
    :class:`phasefilter.model.promp.InteractionModel`'s. Weight vectors are stacked DoF by
    DoF, human blocks first.
    """

    __slots__ = ()

    @classmethod
    def fit(
        cls,
        demos: Sequence[Demonstration],
        n_basis: int = 20,
        *,
        basis_width: float | None = None,
        ridge: float = 1e-6,
        shrinkage: float = 0.02,
        jitter: float = 1e-6,
        obs_noise: float | ArrayLike | str = "auto",
        min_alpha_std: float = 0.01,
        outside: str = "clamp",
        phase: str = "linear",
        align: dict[str, Any] | None = None,
        phases: Sequence[ArrayLike] | None = None,
        noise_time: float | str = "auto",
        coupling: float | str = 1.0,
    ) -> InteractionProMP:
        """Learn the model from demonstrations of different durations (SPEC section 3).

        Each demonstration is regressed on the bases at its own normalised phase
        ``z = t / D_i`` (ridge regression), so no time alignment is needed.

        Parameters
        ----------
        demos : sequence of Demonstration, at least 2, same (n_human, n_robot)
        n_basis : int
            Bases per DoF, N >= 2.
        basis_width : float, optional
            Width ``h`` of the bases (phase units squared); see :class:`GaussianBasis`.
        ridge : float
            Ridge ``lambda`` of the per-demonstration regression.
        shrinkage : float in [0, 1]
            The weight covariance is ``(1 - s) S + s diag(S) + eps I`` with S the sample
            covariance (ddof = 1) of the weight vectors. With M demonstrations S has rank
            at most M - 1, far below (P + Q) N; shrinking towards the diagonal makes it
            full rank while keeping the human-robot correlations (scaled by 1 - s).
        jitter : float
            ``eps`` of each DoF's block relative to the mean diagonal of that block of S
            (plus 1e-12 absolute): a DoF's units never change another DoF's model.
        obs_noise : "auto", float or array_like, shape (n_human,)
            Sensor noise standard deviation of each human DoF (DoF units), added in
            quadrature to the regression residual variance to form ``Sigma_y``. ``"auto"``
            (default): chosen by the held-out evidence of the demonstrations, never below
            3 % of the motion's spread (:mod:`phasefilter.model.noise`); the choice is kept in
            ``info`` (``sensor_std``, ``noise_scale``). Pass the sensor's known noise when
            you have it.
        min_alpha_std : float
            Floor of the alpha prior's standard deviation, relative to its mean (used when
            all demonstrations have nearly the same duration).
        outside : {"clamp", "extend"}
            Meaning of phases outside [0, 1]; see :class:`GaussianBasis`.
        phase : {"linear", "aligned"}
            ``"linear"`` (default, the paper): demonstration m has the phase ``t / D_m``.
            ``"aligned"``: each demonstration gets its own monotone phase, re-estimated in
            turn with the model until the training log-likelihood stops improving
            (:func:`phasefilter.model.alignment.align_demonstrations`; its report is in
            ``info["alignment"]``).
        align : dict, optional
            Options of :func:`phasefilter.model.alignment.align_demonstrations`.
        phases : sequence of array_like, optional
            Each demonstration's own phases, shape (n_steps_m,), increasing from 0 to 1
            (overrides ``phase``).
        noise_time : "auto" or float
            Correlation time (s) of the residuals, which tempers the timing evidence of
            samples close in time (:mod:`phasefilter.model.correlation`). ``"auto"``
            (default): the one whose leave-one-out timing on the demonstrations is best
            scored (0 with fewer than 3; the choice and the held-out coverage are kept in
            ``info``); 0: every sample is independent evidence (the paper).
        coupling : float in [0, 1] or "auto"
            Scale of the human-robot cross blocks of the weight covariance: how far the
            observed human moves the robot's forecast away from the prior's. 1 (default):
            the paper's full conditioning; 0: the prior mean, with its band. ``"auto"``:
            the one whose forecast of held-out demonstrations' rest, by the default online
            estimator after 30, 60 and 90 % of the movement, has the lowest error (1.0 with
            fewer than 3 demonstrations or no robot DoFs;
            :mod:`phasefilter.training.coupling`, the scores in ``info``). Not the
            default: on the data measured it was neutral or worse (the calibration page).
            The human block, hence phase and task recognition, does not depend on it.

        Returns
        -------
        InteractionProMP
        """
        options = {key: value for key, value in locals().items() if key not in _FIT_POSITIONAL}
        return cls(**fit_arguments(demos, n_basis, options))


def _trim_to_onset(
    demos_by_task: Mapping[str, Sequence[Demonstration]],
    trim_onset: bool | float,
    fit_kwargs: dict[str, Any],
) -> tuple[dict[str, list[Demonstration]], float]:
    """The demonstrations cut to their onsets, and the threshold used (``TaskLibrary.fit``).

    With ``trim_onset=True`` the threshold is
    :func:`~phasefilter.model.onset.default_threshold` of all demonstrations, raised above
    the sensor noise of a first, untrimmed fit
    (:func:`~phasefilter.model.onset.noise_robust_threshold`): what a noisy live stream needs.
    """
    if trim_onset is True:
        every = [d for demos in demos_by_task.values() for d in demos]
        first = [InteractionProMP.fit(demos, **fit_kwargs) for demos in demos_by_task.values()]
        noise = np.max([m.info["sensor_std"] for m in first], axis=0)
        threshold = noise_robust_threshold(default_threshold(every), noise)
    else:
        threshold = check_scalar(trim_onset, "trim_onset", 0.0, strict_min=True)
    trimmed = {
        name: [trim_to_onset(d, threshold) for d in demos] for name, demos in demos_by_task.items()
    }
    return trimmed, threshold


class TaskLibrary(TaskModels):
    """Named Interaction ProMPs with a prior over tasks; read-only mapping name -> model.

    Build it with :meth:`fit` or :meth:`load`; :meth:`recognize` is batch recognition.
    Everything else is :class:`phasefilter.model.library.TaskModels`'.

    Parameters
    ----------
    models : mapping of str to InteractionProMP
        At least one; all with the same number of human DoFs.
    prior : mapping of str to float, optional
        Prior task probabilities (normalised here); default uniform.
    """

    __slots__ = ()
    #: The class :meth:`load` builds each task's model as.
    model_class: ClassVar[type[InteractionModel]] = InteractionProMP

    @classmethod
    def fit(
        cls,
        demos_by_task: Mapping[str, Sequence[Demonstration]],
        prior: Mapping[str, float] | None = None,
        *,
        trim_onset: bool | float = False,
        **fit_kwargs: Any,
    ) -> TaskLibrary:
        """Fit one :class:`InteractionProMP` per task.

        Parameters
        ----------
        demos_by_task : mapping of str to sequence of Demonstration
        prior : mapping of str to float, optional
        trim_onset : bool or float
            Cut every demonstration to its detected onset first
            (:func:`phasefilter.trim_to_onset`), with this threshold (DoF units) or, with
            True, :func:`phasefilter.model.onset.default_threshold` of all demonstrations. The
            threshold is kept in every model's ``info["onset_threshold"]``, so that a live
            stream's onset is found by the same rule (:class:`phasefilter.live.Service`) and
            phase 0 means the same at training and at run time.
        **fit_kwargs
            Passed to :meth:`InteractionProMP.fit` (e.g. ``n_basis``, ``obs_noise``), and
            ``noise_time="forecast"``: each task's ``"auto"`` correlation time, then checked
            against one library-wide time by the default estimator's held-out forecast of
            the demonstrations' rest, with the phase stds widened to what held-out phases
            need (:mod:`phasefilter.training.forecast_time`; costs about ten fits). With
            ``obs_noise="auto"`` (the default) every task gets the same sensor noise, the
            largest of the tasks' own choices: one sensor observes them all, and a noise
            that differs by task would favour the noisiest task whenever the observations
            are noisier than the demonstrations.

        Notes
        -----
        With two tasks or more, the correlation time of the task evidence is chosen on the
        demonstrations' held-out recognition and kept in every model's
        ``info["task_time"]`` (:mod:`phasefilter.training.task_time`; the estimators'
        ``temper_tasks`` use it).
        """
        if not isinstance(demos_by_task, Mapping):
            raise TypeError(
                "Expected demos_by_task as a mapping name -> demos, "
                f"got {type(demos_by_task).__name__}"
            )
        if len(demos_by_task) == 0:
            raise ValueError("Expected at least one task in demos_by_task, got an empty mapping")
        noise_time = fit_kwargs.get("noise_time", "auto")
        if isinstance(noise_time, str) and noise_time not in ("auto", "forecast"):
            raise ValueError(
                f"Expected noise_time 'auto', 'forecast' or a float >= 0, got {noise_time!r}"
            )
        forecast = noise_time == "forecast"
        if forecast:  # each task's own first, then the held-out forecast check
            fit_kwargs = {**fit_kwargs, "noise_time": "auto"}
        threshold = None
        if trim_onset is not False:
            demos_by_task, threshold = _trim_to_onset(demos_by_task, trim_onset, fit_kwargs)
        models = {
            name: InteractionProMP.fit(demos, **fit_kwargs) for name, demos in demos_by_task.items()
        }
        if threshold is not None:
            models = {
                name: replace(m, info={**m.info, "onset_threshold": threshold})
                for name, m in models.items()
            }
        if isinstance(fit_kwargs.get("obs_noise", "auto"), str) and len(models) > 1:
            # one sensor for every task: the largest of the tasks' choices (module noise)
            shared = np.max([m.info["sensor_std"] for m in models.values()], axis=0)
            models = {name: m.with_sensor_noise(shared) for name, m in models.items()}
        if len(models) > 1:
            tau, score, n_checks = heldout_task_time(
                demos_by_task,
                models,
                cls(models, prior).log_prior,
                fit_kwargs,
                InteractionProMP.fit,
            )
            chosen = {"task_time": tau, "heldout_task_score": score.tolist()}
            chosen["heldout_task_checks"] = n_checks
            models = {name: replace(m, info={**m.info, **chosen}) for name, m in models.items()}
        if forecast:
            models, _ = heldout_forecast_time(
                demos_by_task, models, prior, fit_kwargs, InteractionProMP.fit
            )
        return cls(models, prior)

    def recognize(
        self,
        t_obs: ArrayLike,
        y_obs: ArrayLike,
        n_alpha: int | None = None,
        rule: str = "plugin",
        *,
        widen: float | None = None,
        obs_noise: float | ArrayLike | None = None,
        reach: float | None = None,
        spacing: str | None = None,
        temper_tasks: bool = DEFAULT_TEMPER_TASKS,
    ) -> Recognition:
        """Which task, at which speed, from partial human observations (SPEC section 6).

        Parameters
        ----------
        t_obs : array_like, shape (n_obs,)
            Seconds since onset.
        y_obs : array_like, shape (n_obs, n_human)
            NaN marks occluded components; nothing observed gives the task prior.
        n_alpha : int, optional
            Alpha grid size A per task (default 35).
        rule : {"plugin", "marginal"}
            ``"plugin"``: score each task by its likelihood at its MAP alpha (the paper);
            ``"marginal"``: by its likelihood averaged over the alpha prior.
        widen : float, optional
            Grid widening, see :func:`phasefilter.inference.grid.posterior.alpha_grid`.
        reach : float, optional
            Tail points for people slower / faster than every demonstration (same).
        spacing : {"log", "quantile"}, optional
            The grid's layout (same; default ``"log"``).
        obs_noise : float or array_like, shape (n_human,), optional
            Sensor noise standard deviation of these observations (DoF units), replacing
            the one the library was fitted with (:meth:`with_sensor_noise`).
        temper_tasks : bool
            Raise the task evidence to the samples' evidence power with the library's
            ``task_time``, as the online estimators' option of that name
            (:func:`phasefilter.model.correlation.evidence_power`; default True).

        Returns
        -------
        Recognition
        """
        if obs_noise is not None:
            return self.with_sensor_noise(obs_noise).recognize(
                t_obs,
                y_obs,
                n_alpha,
                rule,
                widen=widen,
                reach=reach,
                spacing=spacing,
                temper_tasks=temper_tasks,
            )
        n_alpha = grid.DEFAULT_N_ALPHA if n_alpha is None else n_alpha
        widen = grid.DEFAULT_WIDEN if widen is None else widen
        reach = grid.DEFAULT_REACH if reach is None else reach
        spacing = grid.DEFAULT_SPACING if spacing is None else spacing
        t, y = check_observations(t_obs, y_obs, self.n_human)
        far_out = warn_if_out_of_range(self, y) | check_time_base(self, t)
        models = tuple(self._models.values())
        grids = grid.alpha_grids(models, n_alpha, widen, reach, spacing)
        posteriors = tuple(grid.grid_posteriors(models, t, y, grids))
        # correlated residuals (SPEC 9): the samples' evidence power, 1 untempered
        tau = task_evidence_time(models, check_bool(temper_tasks, "temper_tasks"))
        power = evidence_power(t, ~np.isnan(y), tau)
        log_probs = task_log_scores(posteriors, self._log_prior, rule, power)
        if np.isnan(log_probs).any():
            raise ValueError(
                "The task probabilities of these observations are not defined (NaN); "
                f"the largest |y| is {np.nanmax(np.abs(y)):.3g}: a corrupt sample?"
            )
        best = int(np.argmax(log_probs))
        if not far_out:  # a units mistake explains an edge too; one warning is enough
            grid.warn_if_at_grid_edge(self._names[best], posteriors[best])
        return Recognition(self._names, log_probs, posteriors, rule, self, t, y)
