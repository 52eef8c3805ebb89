"""The task library: named Interaction ProMPs with a prior over tasks (SPEC section 6).

:meth:`TaskLibrary.recognize` runs the batch alpha grid of
:mod:`phasefilter.inference.alpha_grid` over every task and returns a
:class:`phasefilter.Recognition` (imported when called: the model does not depend on
inference).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter._validation import check_bool, check_observations, check_scalar
from phasefilter.io import archive
from phasefilter.model.correlation import evidence_power
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.promp import InteractionProMP
from phasefilter.model.task_time import (
    DEFAULT_TEMPER_TASKS,
    heldout_task_time,
    task_evidence_time,
)

if TYPE_CHECKING:
    from phasefilter.inference.run import Recognition

FloatArray = NDArray[np.float64]

LIBRARY_KIND = "TaskLibrary"
LIBRARY_VERSION = 1


#: Observations this many demonstrated spreads away from every task's range draw a warning.
OUT_OF_RANGE_SPREADS = 10.0


def warn_if_out_of_range(library: TaskLibrary, y: FloatArray) -> bool:
    """Warn (UserWarning) when observations lie far outside every task's demonstrated range.

    The range of a task is its prior mean trajectory's span per human DoF; a value more than
    ``OUT_OF_RANGE_SPREADS`` times the span (at least its noise std) outside every task's
    range is implausible: usually other units (millimetres against metres) or another frame.
    Returns whether it warned.
    """
    seen = ~np.isnan(y)
    if not seen.any():
        return False
    lo, hi, scale = library.human_ranges  # (n_tasks, n_human) each, computed once
    dist = np.maximum(lo[:, None, :] - y, y - hi[:, None, :]) / scale[:, None, :]
    worst = float(np.where(seen, dist, -np.inf).max(axis=(1, 2)).min())
    if worst > OUT_OF_RANGE_SPREADS:
        warnings.warn(
            f"Observations lie {worst:.3g} demonstrated ranges outside every task's; are they "
            "in other units (e.g. millimetres against metres) or another frame?",
            UserWarning,
            stacklevel=3,
        )
        return True
    return False


#: Times (s since the onset) beyond this are a clock's, not a movement's (11.6 days).
WALL_CLOCK_S = 1e6


def longest_movement(library: TaskLibrary) -> float:
    """The longest any task's movement plausibly lasts (s): ``D_nom`` at its slowest alpha.

    The slowest alpha is the prior mean less 4 stds, but at least a quarter of the mean.
    """
    return max(
        m.duration / max(m.alpha_mean - 4.0 * m.alpha_std, 0.25 * m.alpha_mean)
        for m in library.values()
    )


def check_time_base(library: TaskLibrary, t: FloatArray, stacklevel: int = 3) -> bool:
    """Refuse or warn about times that are not seconds since the movement's onset.

    Raises ``ValueError`` for times beyond :data:`WALL_CLOCK_S` (wall-clock or epoch
    seconds); warns (``UserWarning``) when the first sample comes after every task's movement
    would have ended (a clock started long before the movement: ``t + 100``), or when the
    samples are further apart than half the longest movement (milliseconds given as
    seconds). Either would otherwise give a confident answer about the wrong thing. Returns
    whether it warned.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return False
    if t.max() > WALL_CLOCK_S:
        raise ValueError(
            f"Expected times in seconds since the movement's onset, got up to {t.max():.6g} s "
            "(wall-clock or epoch time?); subtract the onset's time "
            "(phasefilter.detect_onset finds it)"
        )
    longest = longest_movement(library)
    message = None
    if t.min() > longest:
        message = (
            f"The first sample is at {t.min():.4g} s, after every task's movement would have "
            f"ended ({longest:.3g} s at the slowest): are the times measured from the "
            "movement's onset (phasefilter.detect_onset)?"
        )
    elif t.size >= 2 and np.median(np.diff(np.sort(t))) > 0.5 * longest:
        message = (
            f"Samples are {np.median(np.diff(np.sort(t))):.4g} s apart (median), half as long "
            f"as the longest movement ({longest:.3g} s): are the times in milliseconds?"
        )
    if message:
        warnings.warn(message, UserWarning, stacklevel=stacklevel)
    return message is not None


def _human_ranges(models: tuple[InteractionProMP, ...]) -> tuple[FloatArray, ...]:
    """Per task and human DoF: the prior mean trajectory's min, max and span (>= noise std)."""
    z = np.linspace(0.0, 1.0, 21)
    means = np.stack([m.predict_phase(z).human.mean for m in models])  # (K, 21, P)
    lo, hi = means.min(axis=1), means.max(axis=1)
    noise = np.stack([np.sqrt(m.noise_var[: m.n_human]) for m in models])
    return lo, hi, np.maximum(hi - lo, noise)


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
    from phasefilter.model.onset import default_threshold, noise_robust_threshold, trim_to_onset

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


class TaskLibrary(Mapping[str, InteractionProMP]):
    """Named Interaction ProMPs with a prior over tasks; read-only mapping name -> model.

    Parameters
    ----------
    models : mapping of str to InteractionProMP
        At least one; all with the same number of human DoFs.
    prior : mapping of str to float, optional
        Prior task probabilities (normalised here); default uniform.
    """

    __slots__ = ("_names", "_models", "_log_prior", "_human_ranges")

    def __init__(
        self, models: Mapping[str, InteractionProMP], prior: Mapping[str, float] | None = None
    ) -> None:
        if not isinstance(models, Mapping):
            raise TypeError(
                f"Expected models as a mapping name -> model, got {type(models).__name__}"
            )
        if len(models) == 0:
            raise ValueError("Expected at least one task in the library, got an empty mapping")
        names = tuple(models)
        for name, model in models.items():
            if not isinstance(name, str) or not name:
                raise TypeError(f"Expected task names as non-empty str, got {name!r}")
            if not isinstance(model, InteractionProMP):
                raise TypeError(
                    f"Expected models[{name!r}] as an InteractionProMP, got {type(model).__name__}"
                )
        n_human = {name: model.n_human for name, model in models.items()}
        if len(set(n_human.values())) != 1:
            raise ValueError(f"Expected every task with the same n_human, got {n_human}")
        if prior is None:
            log_prior = np.full(len(names), -np.log(len(names)))
        else:
            if set(prior) != set(names):
                raise ValueError(
                    f"Expected prior with the task names {sorted(names)}, got {sorted(prior)}"
                )
            p = np.array([float(prior[name]) for name in names])
            if not np.isfinite(p).all() or (p < 0).any() or p.sum() <= 0:
                raise ValueError(
                    f"Expected prior probabilities >= 0, not all zero, got {dict(prior)}"
                )
            with np.errstate(divide="ignore"):
                log_prior = np.log(p / p.sum())
        self._names = names
        self._models = dict(models)
        self._log_prior = log_prior
        self._log_prior.setflags(write=False)
        self._human_ranges = _human_ranges(tuple(self._models.values()))

    # Mapping protocol
    def __getitem__(self, name: str) -> InteractionProMP:
        try:
            return self._models[name]
        except KeyError:
            raise KeyError(f"Unknown task {name!r}; the library has {list(self._names)}") from None

    def __iter__(self):  # noqa: D105
        return iter(self._names)

    def __len__(self) -> int:  # noqa: D105
        return len(self._names)

    def __repr__(self) -> str:  # noqa: D105
        return f"TaskLibrary({list(self._names)})"

    @property
    def human_ranges(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Each task's prior mean human trajectory: min, max, span; arrays (n_tasks, n_human)."""
        return self._human_ranges

    @property
    def names(self) -> tuple[str, ...]:
        """Task names in library order."""
        return self._names

    @property
    def log_prior(self) -> FloatArray:
        """``log p(k)``, array shape (n_tasks,)."""
        return self._log_prior

    @property
    def prior(self) -> dict[str, float]:
        """Task name to prior probability."""
        return dict(zip(self._names, np.exp(self._log_prior).tolist(), strict=True))

    @property
    def n_human(self) -> int:
        """Number of observed human DoFs P shared by all tasks."""
        return self._models[self._names[0]].n_human

    def index(self, name: str) -> int:
        """Position of task ``name``; ``ValueError`` if unknown."""
        if name not in self._models:
            raise ValueError(f"Unknown task {name!r}; expected one of {list(self._names)}")
        return self._names.index(name)

    def with_sensor_noise(self, sensor_std: float | ArrayLike) -> TaskLibrary:
        """The same library with another sensor noise on every task's human DoFs.

        Use it when the observations come from a different sensor than the one the
        library was fitted for (see :meth:`InteractionProMP.with_sensor_noise`).

        Parameters
        ----------
        sensor_std : float or array_like, shape (n_human,)
            Standard deviation (DoF units), >= 0.
        """
        models = {name: m.with_sensor_noise(sensor_std) for name, m in self._models.items()}
        return TaskLibrary(models, dict(zip(self._names, np.exp(self._log_prior), strict=True)))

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
            Passed to :meth:`InteractionProMP.fit` (e.g. ``n_basis``, ``obs_noise``). With
            ``obs_noise="auto"`` (the default) every task gets the same sensor noise, the
            largest of the tasks' own choices: one sensor observes them all, and a noise
            that differs by task would favour the noisiest task whenever the observations
            are noisier than the demonstrations.

        With two tasks or more, the correlation time of the task evidence is chosen on the
        demonstrations' held-out recognition and kept in every model's
        ``info["task_time"]`` (:mod:`phasefilter.model.task_time`; the estimators'
        ``temper_tasks`` use it).
        """
        if not isinstance(demos_by_task, Mapping):
            raise TypeError(
                "Expected demos_by_task as a mapping name -> demos, "
                f"got {type(demos_by_task).__name__}"
            )
        if len(demos_by_task) == 0:
            raise ValueError("Expected at least one task in demos_by_task, got an empty mapping")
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
                demos_by_task, models, cls(models, prior).log_prior, fit_kwargs
            )
            chosen = {"task_time": tau, "heldout_task_score": score.tolist()}
            chosen["heldout_task_checks"] = n_checks
            models = {name: replace(m, info={**m.info, **chosen}) for name, m in models.items()}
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
            Grid widening, see :func:`phasefilter.inference.alpha_grid.alpha_grid`.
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
        from phasefilter.inference import alpha_grid as grid
        from phasefilter.inference.run import Recognition, task_log_scores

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

    # ---------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save every model and the task prior to one versioned ``.npz`` file."""
        arrays: dict[str, Any] = {"log_prior": self._log_prior}
        metas = []
        for k, name in enumerate(self._names):
            model_arrays, meta = self._models[name].to_arrays()
            arrays.update({f"task{k}/{key}": value for key, value in model_arrays.items()})
            metas.append(meta)
        return archive.save_archive(
            path,
            LIBRARY_KIND,
            LIBRARY_VERSION,
            arrays,
            {"names": list(self._names), "models": metas},
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TaskLibrary:
        """Load a file written by :meth:`save`; ``ValueError`` on a bad file."""
        arrays, header = archive.load_archive(path, LIBRARY_KIND, (LIBRARY_VERSION,))
        try:
            names, metas = header["names"], header["models"]
            models = {}
            for k, (name, meta) in enumerate(zip(names, metas, strict=True)):
                keys = ("mean", "cov", "noise_var")
                archive.require_arrays(arrays, tuple(f"task{k}/{key}" for key in keys), path)
                models[name] = InteractionProMP.from_arrays(
                    {key: arrays[f"task{k}/{key}"] for key in keys}, meta
                )
            prior = dict(zip(names, np.exp(arrays["log_prior"]).tolist(), strict=True))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"Cannot read {path}: incomplete library header ({exc})") from exc
        return cls(models, prior)
