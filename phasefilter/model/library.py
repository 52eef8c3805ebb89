"""The learnt task models: named Interaction models with a prior over tasks (SPEC section 6).

:class:`TaskModels` is the data every estimator reads (models, names, task prior, files);
:class:`phasefilter.TaskLibrary` adds ``fit`` and batch ``recognize`` above the inference
layer (:mod:`phasefilter.training.models`).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core import archive
from phasefilter._core.types import FloatArray
from phasefilter.model.promp import InteractionModel

LIBRARY_KIND = "TaskLibrary"
LIBRARY_VERSION = 1


#: Observations this many demonstrated spreads away from every task's range draw a warning.
OUT_OF_RANGE_SPREADS = 10.0


def warn_if_out_of_range(library: TaskModels, y: FloatArray) -> bool:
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


def longest_movement(library: TaskModels) -> float:
    """The longest any task's movement plausibly lasts (s): ``D_nom`` at its slowest alpha.

    The slowest alpha is the prior mean less 4 stds, but at least a quarter of the mean.
    """
    return max(
        m.duration / max(m.alpha_mean - 4.0 * m.alpha_std, 0.25 * m.alpha_mean)
        for m in library.values()
    )


def check_time_base(library: TaskModels, t: FloatArray, stacklevel: int = 3) -> bool:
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


def _human_ranges(models: tuple[InteractionModel, ...]) -> tuple[FloatArray, ...]:
    """Per task and human DoF: the prior mean trajectory's min, max and span (>= noise std)."""
    z = np.linspace(0.0, 1.0, 21)
    means = np.stack([m.predict_phase(z).human.mean for m in models])  # (K, 21, P)
    lo, hi = means.min(axis=1), means.max(axis=1)
    noise = np.stack([np.sqrt(m.noise_var[: m.n_human]) for m in models])
    return lo, hi, np.maximum(hi - lo, noise)


class TaskModels(Mapping[str, InteractionModel]):
    """Named Interaction ProMPs with a prior over tasks; read-only mapping name -> model.

    Parameters
    ----------
    models : mapping of str to InteractionModel
        At least one; all with the same number of human DoFs.
    prior : mapping of str to float, optional
        Prior task probabilities (normalised here); default uniform.
    """

    __slots__ = ("_names", "_models", "_log_prior", "_human_ranges")
    #: The class :meth:`load` builds each task's model as.
    model_class: ClassVar[type[InteractionModel]] = InteractionModel

    def __init__(
        self, models: Mapping[str, InteractionModel], prior: Mapping[str, float] | None = None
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
            if not isinstance(model, InteractionModel):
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
    def __getitem__(self, name: str) -> InteractionModel:
        try:
            return self._models[name]
        except KeyError:
            raise KeyError(f"Unknown task {name!r}; the library has {list(self._names)}") from None

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self._names)})"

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

    def with_sensor_noise(self, sensor_std: float | ArrayLike) -> TaskModels:
        """The same library with another sensor noise on every task's human DoFs.

        Use it when the observations come from a different sensor than the one the
        library was fitted for (see :meth:`InteractionModel.with_sensor_noise`).

        Parameters
        ----------
        sensor_std : float or array_like, shape (n_human,)
            Standard deviation (DoF units), >= 0.
        """
        models = {name: m.with_sensor_noise(sensor_std) for name, m in self._models.items()}
        return type(self)(models, dict(zip(self._names, np.exp(self._log_prior), strict=True)))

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
    def load(cls, path: str | os.PathLike[str], *, verify: bool = True) -> TaskModels:
        """Load a file written by :meth:`save`; ``ValueError`` on a bad file.

        ``verify=False`` loads a file without checksums (with a warning; see
        :func:`phasefilter._core.archive.load_archive`).
        """
        arrays, header = archive.load_archive(path, LIBRARY_KIND, (LIBRARY_VERSION,), verify=verify)
        try:
            names, metas = header["names"], header["models"]
            models = {}
            for k, (name, meta) in enumerate(zip(names, metas, strict=True)):
                keys = ("mean", "cov", "noise_var")
                archive.require_arrays(arrays, tuple(f"task{k}/{key}" for key in keys), path)
                models[name] = cls.model_class.from_arrays(
                    {key: arrays[f"task{k}/{key}"] for key in keys}, meta
                )
            prior = dict(zip(names, np.exp(arrays["log_prior"]).tolist(), strict=True))
            return cls(models, prior)
        except Exception as exc:  # a header that parses but does not describe a library
            raise ValueError(f"Cannot read {path}: incomplete library header ({exc})") from exc
