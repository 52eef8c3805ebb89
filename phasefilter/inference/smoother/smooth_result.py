"""What smoothing a session gives: per task the Laplace posterior, and the whole result.

:class:`SmoothResult` is a :class:`phasefilter.inference.task_posterior.TaskPosterior` whose phase
and prediction at a time are read at that time's anchor (the latest sample at or before
it); it saves to and loads from a checksummed archive.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.polynomial.hermite_e import hermegauss
from numpy.typing import ArrayLike, NDArray

from phasefilter._core.deprecation import warn_renamed
from phasefilter._core.quadrature import condition_on_nodes
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array
from phasefilter.inference.smoother.problem import TaskProblem
from phasefilter.inference.task_posterior import TaskPosterior
from phasefilter.io.session import Session
from phasefilter.model.library import TaskModels
from phasefilter.model.phase_map import PhaseMap, gaussian_components
from phasefilter.model.posterior import TrajectoryDistribution, WeightPosterior
from phasefilter.model.promp import InteractionModel

_ALPHA_NODES, _ALPHA_WEIGHTS = hermegauss(7)
_ALPHA_WEIGHTS = _ALPHA_WEIGHTS / _ALPHA_WEIGHTS.sum()
RESULT_KIND = "SmoothResult"
RESULT_VERSION = 1


@dataclass(frozen=True, eq=False)
class TaskSmooth:
    """The smoothed posterior of one task (Laplace approximation at the MAP).

    Attributes
    ----------
    name : str
    model : InteractionModel
    timing : {"variable", "constant"}
    t : array, shape (n_samples,)
        Anchor times: the session's samples (variable timing).
    state_mean : array, shape (n_anchors, n_timing)
        ``(z, log zdot)`` per sample (variable) or ``alpha`` once (constant; n_anchors 1).
    state_cov : array, shape (n_anchors, n_timing, n_timing)
    state_cross : array, shape (n_anchors, n_timing, n_human * n_basis)
        Covariance between each anchor's timing and the human weights.
    weights_mean, weights_cov : arrays, shapes (n_h,) and (n_h, n_h)
        Marginal posterior of the human weights ``w_H``.
    log_evidence : float
    n_observed : int
    iterations : int
        Optimiser iterations (0 for the fixed-lag smoother).
    """

    name: str
    model: InteractionModel
    timing: str
    t: FloatArray
    state_mean: FloatArray
    state_cov: FloatArray
    state_cross: FloatArray
    weights_mean: FloatArray
    weights_cov: FloatArray
    log_evidence: float
    n_observed: int
    iterations: int = 0

    def __repr__(self) -> str:
        return (
            f"TaskSmooth({self.name!r}, timing={self.timing!r}, n_anchors="
            f"{self.state_mean.shape[0]}, log_evidence={self.log_evidence:.4g}, "
            f"iterations={self.iterations})"
        )

    def anchor(self, t: FloatArray) -> NDArray[np.intp]:
        """Index of the anchor each time is read from (the latest sample at or before it)."""
        if self.timing == "constant":
            return np.zeros(np.shape(t), np.intp)
        return np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 1)

    def phase_map(self, j: int) -> PhaseMap:
        """The timing belief read at anchor ``j``."""
        return self._components(j, True)[0]

    def _components(self, j: int, average: bool) -> tuple[PhaseMap, FloatArray, FloatArray]:
        """Phase map, human-weight means at its components (C, n_h) and their covariance."""
        mean, cov, cross = self.state_mean[j], self.state_cov[j], self.state_cross[j]
        duration = self.model.duration
        if self.timing == "variable":
            return gaussian_components(
                float(self.t[j]),
                mean,
                cov,
                self.weights_mean,
                self.weights_cov,
                cross,
                duration,
                average,
            )
        if not average:
            return (
                PhaseMap.constant(float(mean[0]), duration),
                self.weights_mean[None],
                (self.weights_cov),
            )
        std = float(np.sqrt(max(cov[0, 0], 0.0)))
        nodes = np.maximum(mean[0] + std * _ALPHA_NODES, 1e-9)[:, None]
        pm = PhaseMap(np.zeros(nodes.shape[0]), nodes[:, 0] / duration, _ALPHA_WEIGHTS, duration)
        means_h, cov_h = condition_on_nodes(
            self.weights_mean, self.weights_cov, mean, cov, cross, nodes
        )
        return pm, means_h, cov_h

    def weight_posterior(self, j: int = -1, average: bool = True) -> WeightPosterior:
        """Weights (human and robot) jointly with the timing at anchor ``j`` (a mixture).

        ``average=False``: at the anchor's most probable timing, with the marginal weights.
        """
        j = int(np.arange(self.state_mean.shape[0])[j])
        pm, means_h, cov_h = self._components(j, average)
        return self.model.mixture_from_human(pm, means_h, cov_h[None], None, self.n_observed)

    def phase(self, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Mean and std of the phase (clipped to [0, 1]) at times ``t``, shapes (n_t,)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        mean, std = np.empty(t.shape), np.empty(t.shape)
        index = self.anchor(t)
        for j in np.unique(index):
            sel = index == j
            mean[sel], std[sel] = self.phase_map(int(j)).phase(t[sel])
        return mean, std

    def predict(
        self,
        t: ArrayLike,
        include_noise: bool = False,
        average: bool = True,
        min_weight: float = 1e-6,
    ) -> TrajectoryDistribution:
        """Smoothed distribution of every DoF at times ``t`` (s), each read at its anchor."""
        t = check_float_array(np.atleast_1d(np.asarray(t, dtype=np.float64)), "t", ndim=1)
        index = self.anchor(t)
        dim = self.model.n_dofs
        mean, var = np.empty((t.size, dim)), np.empty((t.size, dim))
        for j in np.unique(index):
            sel = index == j
            dist = self.model.predict(
                t[sel],
                self.weight_posterior(int(j), average),
                include_noise=include_noise,
                min_weight=min_weight,
            )
            mean[sel], var[sel] = dist.mean, dist.var
        return TrajectoryDistribution(t, mean, var, self.model.n_human)


def whitened_task_smooth(
    name: str,
    problem: TaskProblem,
    timing: str,
    state_mean: FloatArray,
    state_cov: FloatArray,
    cross_eps: FloatArray,
    eps: FloatArray,
    cov_eps: FloatArray,
    log_evidence: float,
    iterations: int,
) -> TaskSmooth:
    """A :class:`TaskSmooth` from a posterior over the whitened weights ``eps``.

    ``w_H = mu_H + L eps``: the weights' mean, ``L cov_eps L^T`` and ``cross_eps L^T``
    (covariances symmetrised). Shapes: ``state_mean`` (n_anchors, d), ``state_cov``
    (n_anchors, d, d), ``cross_eps`` (n_anchors, d, rank), ``cov_eps`` (rank, rank).
    """
    L = problem.factor
    cov_h = L @ cov_eps @ L.T
    return TaskSmooth(
        name,
        problem.model,
        timing,
        problem.t.copy() if timing == "variable" else np.zeros(1),
        state_mean,
        0.5 * (state_cov + np.swapaxes(state_cov, 1, 2)),
        cross_eps @ L.T,
        problem.weights_h(eps),
        0.5 * (cov_h + cov_h.T),
        log_evidence,
        problem.n_observed,
        iterations,
    )


@dataclass(frozen=True, eq=False)
class SmoothResult(TaskPosterior):
    """A recorded session smoothed under every task of a library.

    Attributes
    ----------
    names : tuple of str
    method : {"batch", "fixed-lag"}
    timing : {"variable", "constant"}
    tasks : dict of str to TaskSmooth
        The smoothed tasks (``smooth(tasks="likely")`` leaves out the unlikely ones).
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(task | session)``. Batch: each task's Laplace-approximate
        evidence (:func:`~phasefilter.inference.smoother.laplace.laplace_log_evidence`),
        raised to the samples' evidence power as the filters' task scores
        (:func:`phasefilter.model.correlation.evidence_power`), plus the library's log
        prior. Fixed-lag: the forward Kalman filter's evidence (the
        fixed-lag smoother has none of its own).
    session : Session
    """

    names: tuple[str, ...]
    method: str
    timing: str
    tasks: dict[str, TaskSmooth]
    log_probabilities: FloatArray
    session: Session
    failures: dict[str, str] = field(default_factory=dict)

    @property
    def t(self) -> float:
        """Time of the session's last sample (s since onset)."""
        return float(self.session.t[-1]) if self.session.n_samples else 0.0

    @property
    def log_evidence(self) -> dict[str, float]:
        """Each task's log evidence ``log p(session | task)`` (-inf: not smoothed)."""
        return {n: self.tasks[n].log_evidence if n in self.tasks else -np.inf for n in self.names}

    def _task(self, task: str | None) -> TaskSmooth:
        return self._smoothed(self.index(task))

    def _smoothed(self, k: int) -> TaskSmooth:
        name = self.names[k]
        if name not in self.tasks:
            why = self.failures.get(name, "not smoothed")
            raise ValueError(f"Task {name!r} has no smoothed posterior: {why}")
        return self.tasks[name]

    @property
    def phase_maps(self) -> dict[str, PhaseMap]:
        """Per smoothed task: the timing belief at the last sample."""
        return {n: self._phase_map(self.names.index(n)) for n in self.names if n in self.tasks}

    def _model(self, k: int) -> InteractionModel:
        return self._smoothed(k).model

    def _phase_map(self, k: int) -> PhaseMap:
        return self._smoothed(k).phase_map(-1)

    def _phase(self, k: int, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self._smoothed(k).phase(t)

    def _weight_posterior(self, k: int, average: bool) -> WeightPosterior:
        return self._smoothed(k).weight_posterior(-1, average)

    def _predict(self, k: int, t: FloatArray, average: bool, **kwargs: Any) -> Any:
        if kwargs.pop("full_cov", False):
            raise ValueError("Expected full_cov=False for a smoothed session (read per anchor)")
        return self._smoothed(k).predict(t, average=average, **kwargs)

    @property
    def weights(self) -> WeightPosterior:
        """Weight posterior of the best task, jointly with the timing at the last sample."""
        return self.weight_posterior()

    def __repr__(self) -> str:
        p = ", ".join(f"{n}={v:.3g}" for n, v in self.probabilities.items())
        return (
            f"SmoothResult(method={self.method!r}, timing={self.timing!r}, "
            f"n_samples={self.session.n_samples}, task={self.task!r}, p: {p})"
        )

    # ------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the smoothed moments (not the models) to a versioned ``.npz``, atomically.

        Holds per task the anchors, timing moments, weight moments and evidence, plus the
        session and, on a grid of 200 times over the session, the phase mean/std and the
        predicted mean/std of every DoF. :meth:`load` reads it back with a library.
        """
        from phasefilter._core import archive

        arrays: dict[str, Any] = {
            "log_probabilities": self.log_probabilities,
            "session/t": self.session.t,
            "session/y": self.session.y,
        }
        if self.session.robot is not None:
            arrays["session/robot"] = self.session.robot
        grid = np.linspace(0.0, max(self.session.duration, 1e-6), 200)
        arrays["grid/t"] = grid
        for k, name in enumerate(self.names):
            if name not in self.tasks:
                continue
            ts = self.tasks[name]
            for key in ("t", "state_mean", "state_cov", "state_cross"):
                arrays[f"task{k}/{key}"] = getattr(ts, key)
            arrays[f"task{k}/weights_mean"] = ts.weights_mean
            arrays[f"task{k}/weights_cov"] = ts.weights_cov
            arrays[f"task{k}/phase_mean"], arrays[f"task{k}/phase_std"] = ts.phase(grid)
            dist = ts.predict(grid)
            arrays[f"task{k}/predict_mean"], arrays[f"task{k}/predict_std"] = dist.mean, dist.std
        meta = {
            "names": list(self.names),
            "method": self.method,
            "timing": self.timing,
            "smoothed": [n in self.tasks for n in self.names],
            "log_evidence": [
                float(self.log_evidence[n]) if n in self.tasks else None for n in self.names
            ],
            "n_observed": [self.tasks[n].n_observed if n in self.tasks else 0 for n in self.names],
            "iterations": [self.tasks[n].iterations if n in self.tasks else 0 for n in self.names],
            "failures": dict(self.failures),
            "session_metadata": self.session.metadata,
        }
        return archive.save_archive(path, RESULT_KIND, RESULT_VERSION, arrays, meta)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], library: TaskModels, *, verify: bool = True
    ) -> SmoothResult:
        """Read a :meth:`save` file; ``library`` supplies the models by name.

        Raises
        ------
        ValueError
            A damaged or incomplete file, or a library without the file's tasks.
        """
        from phasefilter._core import archive

        arrays, header = archive.load_archive(path, RESULT_KIND, (RESULT_VERSION,), verify=verify)
        try:
            names = tuple(header["names"])
            missing = [n for n in names if n not in library]
            if missing:
                raise ValueError(f"Expected a library with the tasks {missing} of {path}")
            tasks = {}
            smoothed = header.get("smoothed", [True] * len(names))
            for k, name in enumerate(names):
                if not smoothed[k]:
                    continue
                keys = (
                    "t",
                    "state_mean",
                    "state_cov",
                    "state_cross",
                    "weights_mean",
                    "weights_cov",
                )
                archive.require_arrays(arrays, tuple(f"task{k}/{key}" for key in keys), path)
                tasks[name] = TaskSmooth(
                    name,
                    library[name],
                    header["timing"],
                    *(arrays[f"task{k}/{key}"] for key in keys),
                    float(header["log_evidence"][k]),
                    int(header["n_observed"][k]),
                    int(header["iterations"][k]),
                )
            session = Session(
                arrays["session/t"],
                arrays["session/y"],
                header.get("session_metadata", {}),
                arrays.get("session/robot"),
            )
            return cls(
                names,
                header["method"],
                header["timing"],
                tasks,
                arrays["log_probabilities"],
                session,
                dict(header.get("failures", {})),
            )
        except Exception as exc:  # a header that parses but does not describe a result
            if isinstance(exc, ValueError) and str(path) in str(exc):
                raise
            raise ValueError(f"Cannot read {path}: incomplete SmoothResult ({exc})") from exc


def load_result(path: str | os.PathLike[str], library: TaskModels) -> SmoothResult:
    """Deprecated name of :meth:`SmoothResult.load`."""
    warn_renamed("load_result", "SmoothResult.load")
    return SmoothResult.load(path, library)
