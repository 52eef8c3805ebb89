"""The stateful online filter a robot program calls in its control loop.

``OnlineFilter`` is the only mutable object of the package: it holds the current state of
a pure estimator (:mod:`phasefilter.estimators`: the recursive alpha grid or the joint
phase-and-weights Kalman bank, chosen by name from a registry) and returns immutable
:class:`Belief` snapshots. It validates samples, keeps time order and records; it never
asks which estimator it drives. A rejected sample leaves it unchanged.
:func:`filter_session` runs an estimator over a recorded session and keeps every step.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phasefilter import _repr
from phasefilter._validation import check_float_array, check_phase_times, check_scalar
from phasefilter.estimators import Estimator, FilterResult, make_estimator
from phasefilter.estimators.base import options_of
from phasefilter.grid import PhasePosterior
from phasefilter.phase import PhaseMap, log_normalize
from phasefilter.promp import TrajectoryDistribution, WeightPosterior
from phasefilter.session import Session, SessionRecorder
from phasefilter.tasks import TaskLibrary, warn_if_out_of_range

FloatArray = NDArray[np.float64]


class Estimate(NamedTuple):
    """A scalar estimate (posterior mean) and its posterior standard deviation."""

    value: float
    std: float

    def __repr__(self) -> str:
        return f"Estimate({_repr.estimate(self.value, self.std)})"

    def __str__(self) -> str:
        return _repr.estimate(self.value, self.std)


class Belief:
    """What the filter believes after the latest sample.

    The task probabilities are computed with the belief; the timing (phase maps, phase and
    alpha estimates) on first access and then kept, so a controller that reads only
    ``task`` or ``probabilities`` pays nothing for it.

    Attributes
    ----------
    t : float
        Time of the latest sample (s since onset); 0 before any sample.
    n_samples : int
        Samples received (including all-NaN ones).
    names : tuple of str
    log_probabilities : array, shape (n_tasks,)
        Normalised ``log p(task | samples)``.
    method : str
    phase_maps : dict of str to PhaseMap
        Per task: the whole timing belief (``phase_maps[name].phase(t)`` at any time).
    alpha : dict of str to Estimate
        Per task: posterior mean and standard deviation of the temporal scaling alpha.
    phase : dict of str to Estimate
        Per task: posterior mean and standard deviation of the phase at ``t``, clipped to
        [0, 1] (the moments of the clipped phase).
    map_alpha : dict of str to float
        Per task: the most probable alpha (the paper's ``alpha*`` for the grid).
    """

    __slots__ = ("t", "n_samples", "names", "log_probabilities", "method", "_maps", "_timing")

    def __init__(
        self,
        t: float,
        n_samples: int,
        names: tuple[str, ...],
        log_probabilities: FloatArray,
        method: str,
        phase_maps: dict[str, PhaseMap] | Callable[[], dict[str, PhaseMap]],
    ) -> None:
        log_probabilities = np.array(log_probabilities, dtype=np.float64)
        log_probabilities.setflags(write=False)
        for name, value in (
            ("t", float(t)),
            ("n_samples", int(n_samples)),
            ("names", tuple(names)),
            ("log_probabilities", log_probabilities),
            ("method", method),
            ("_maps", phase_maps),
            ("_timing", None),
        ):
            object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"A Belief is a snapshot; its {name!r} cannot be set")

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle (and copy) with the timing read, not the estimator state behind it."""
        fields = (self.t, self.n_samples, self.names, self.log_probabilities, self.method)
        return (Belief, (*fields, self.phase_maps))

    @classmethod
    def from_state(
        cls,
        estimator: Estimator,
        state: Any,
        names: tuple[str, ...],
        log_prior: FloatArray,
        n_samples: int,
    ) -> Belief:
        """Read the belief off an estimator state (timing read later, on first access).

        Relies on the protocol's promise that ``estimator.phase_map`` reads only the parts
        of a state that later updates never recycle (see :mod:`phasefilter.estimators`).
        """
        log_probs = log_normalize(estimator.task_scores(state) + log_prior)
        return cls(
            state.t,
            n_samples,
            names,
            log_probs,
            estimator.name,
            lambda: {name: estimator.phase_map(state, k) for k, name in enumerate(names)},
        )

    def _timing_parts(self) -> tuple[Any, ...]:
        if self._timing is None:
            maps = self._maps() if callable(self._maps) else dict(self._maps)
            alpha, phase = {}, {}
            for name, pm in maps.items():
                alpha[name] = Estimate(*map(float, pm.alpha()))
                z, z_std = pm.phase(self.t)
                phase[name] = Estimate(float(z), float(z_std))
            map_alpha = {name: pm.map_alpha for name, pm in maps.items()}
            object.__setattr__(self, "_timing", (maps, alpha, phase, map_alpha))
            object.__setattr__(self, "_maps", maps)  # drop the reference to the state
        return self._timing

    @property
    def phase_maps(self) -> dict[str, PhaseMap]:
        """Per task: the whole timing belief."""
        return self._timing_parts()[0]

    @property
    def alpha(self) -> dict[str, Estimate]:
        """Per task: mean and std of the temporal scaling alpha."""
        return self._timing_parts()[1]

    @property
    def phase(self) -> dict[str, Estimate]:
        """Per task: mean and std of the (clipped) phase at ``t``."""
        return self._timing_parts()[2]

    @property
    def map_alpha(self) -> dict[str, float]:
        """Per task: the most probable alpha."""
        return self._timing_parts()[3]

    def __repr__(self) -> str:
        best = self.task
        p = np.exp(self.log_probabilities.max())
        return (
            f"Belief(t={self.t:.4g} s, n_samples={self.n_samples}, task={best!r} (p={p:.3g}), "
            f"phase={self.phase[best]!r}, alpha={self.alpha[best]!r}, method={self.method!r})"
        )

    @property
    def task(self) -> str:
        """Most probable task."""
        return self.names[int(np.argmax(self.log_probabilities))]

    @property
    def probabilities(self) -> dict[str, float]:
        """Task name to probability (sums to one)."""
        return dict(zip(self.names, np.exp(self.log_probabilities).tolist(), strict=True))


@dataclass(frozen=True, slots=True)
class FilterHistory:
    """Beliefs over time, one row per sample (``OnlineFilter(record=True)``).

    Attributes
    ----------
    names : tuple of str
    t : array, shape (n_samples,)
    y : array, shape (n_samples, n_human)
        The raw samples, NaN where occluded: together with ``t`` a recorded session.
    probabilities : array, shape (n_samples, n_tasks)
    alpha, alpha_std, phase, phase_std : arrays, shape (n_samples, n_tasks)
    method : str
    """

    names: tuple[str, ...]
    t: FloatArray
    y: FloatArray
    probabilities: FloatArray
    alpha: FloatArray
    alpha_std: FloatArray
    phase: FloatArray
    phase_std: FloatArray
    method: str

    def __repr__(self) -> str:
        span = f", t={_repr.num(self.t[0])}-{_repr.num(self.t[-1])} s" if self.t.size else ""
        return (
            f"FilterHistory(n_samples={self.t.size}, tasks={list(self.names)}, "
            f"method={self.method!r}{span})"
        )

    def to_session(self, **metadata: Any) -> Session:
        """The recorded samples as a :class:`phasefilter.Session` (e.g. for offline smoothing)."""
        return Session(self.t, self.y, {"filter": self.method, **metadata})


class OnlineFilter:
    """Feed human samples as they arrive; read task, phase, speed and robot prediction.

    Parameters
    ----------
    library : TaskLibrary
        Task models; they must share one basis (fit them with the same ``n_basis``).
    method : str
        A registered estimator (:func:`phasefilter.estimators.estimator_names`):
        ``"grid"``: the paper's alpha grid, one Gaussian per (task, alpha) updated per
        sample; after every sample it equals the batch :meth:`TaskLibrary.recognize` on all
        samples so far. ``"kalman"``: the joint phase-and-weights EKF per task, which
        follows speed changes within a movement and an uncertain onset.
    n_alpha : int, optional
        Grid size per task (grid method; default 25).
    record : bool
        Keep every sample and belief; :meth:`history` returns them as arrays.
    obs_noise : float or array_like, shape (n_human,), optional
        Sensor noise standard deviation of the stream (DoF units), replacing the one the
        library was fitted with (:meth:`TaskLibrary.with_sensor_noise`).
    recorder : SessionRecorder, optional
        Every accepted sample is appended (and flushed) to it before the belief is updated,
        so a crash leaves the stream on disk.
    **options
        The estimator's own settings: grid ``widen``, ``rule`` ("plugin" or "marginal");
        kalman ``onset_std``, ``rate_noise``, ``rate_std``
        (:class:`phasefilter.estimators.GridBank`, :class:`phasefilter.estimators.KalmanBank`).
        An option the estimator does not take is a ``TypeError``.
    """

    def __init__(
        self,
        library: TaskLibrary,
        method: str = "grid",
        n_alpha: int | None = None,
        *,
        record: bool = False,
        obs_noise: float | ArrayLike | None = None,
        recorder: SessionRecorder | None = None,
        **options: Any,
    ) -> None:
        if recorder is not None and not isinstance(recorder, SessionRecorder):
            raise TypeError(
                f"Expected recorder as a SessionRecorder, got {type(recorder).__name__}"
            )
        if recorder is not None and recorder.n_human != library.n_human:
            raise ValueError(
                f"Expected a recorder of {library.n_human} human DoFs, got {recorder.n_human}"
            )
        self.recorder = recorder
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        if obs_noise is not None:
            library = library.with_sensor_noise(obs_noise)
        self.library = library
        self._models = tuple(library[name] for name in library.names)
        self.estimator = make_estimator(
            method, self._models, **options_of({"n_alpha": n_alpha, **options})
        )
        self.method = self.estimator.name
        self.record = bool(record)
        self.reset()

    def __repr__(self) -> str:
        return (
            f"OnlineFilter({self.estimator!r}, tasks={list(self.library.names)}, "
            f"n_samples={self._n_samples}, t={self._t:.4g} s)"
        )

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget every sample (and the recorded history)."""
        self._state = self.estimator.init()
        self._spare = None  # a state whose buffers the next update may overwrite
        self._t = 0.0
        self._n_samples = 0
        self._range_checked = False  # the units check runs on the first seen sample
        self._records: list[tuple[float, FloatArray, Belief]] = []
        self._belief = self._make_belief()

    @property
    def state(self) -> Any:
        """The estimator's current (immutable) state."""
        return self._state

    @property
    def belief(self) -> Belief:
        """The latest belief (the prior before any sample)."""
        return self._belief

    @property
    def n_human(self) -> int:
        """Number of human DoFs P a sample must have."""
        return self.library.n_human

    def update(self, t: float, y: ArrayLike) -> Belief:
        """Take one sample.

        Parameters
        ----------
        t : float
            Seconds since onset, >= 0 and not before the previous sample.
        y : array_like, shape (n_human,)
            NaN marks occluded components; an all-NaN sample advances time only.

        Returns
        -------
        Belief

        Raises
        ------
        ValueError, TypeError
            On a bad sample; the filter state is then unchanged.
        """
        t = check_scalar(t, "t", minimum=0.0)
        if t < self._t:
            raise ValueError(
                f"Expected t >= {self._t:.6g} (the previous sample's time; time must not go "
                f"backwards), got {t:.6g}"
            )
        y = check_float_array(y, "y", ndim=1, allow_nan=True)
        if y.shape != (self.n_human,):
            raise ValueError(f"Expected y with shape ({self.n_human},), got {y.shape}")
        if not self._range_checked and not np.isnan(y).all():
            self._range_checked = warn_if_out_of_range(self.library, y[None, :]) or True
        if self.recorder is not None:  # on disk before the belief changes
            self.recorder.append(t, y)
        state = self.estimator.update(self._state, t, y, self._spare)
        if getattr(state, "mean", None) is not getattr(self._state, "mean", None):
            self._spare = self._state
        self._state, self._t = state, t
        self._n_samples += 1
        self._belief = self._make_belief()
        if self.record:
            self._records.append((t, y.copy(), self._belief))
        return self._belief

    def _make_belief(self) -> Belief:
        return Belief.from_state(
            self.estimator,
            self._state,
            self.library.names,
            self.library.log_prior,
            self._n_samples,
        )

    # --------------------------------------------------------------- beliefs
    def phase_posteriors(self) -> tuple[PhasePosterior, ...]:
        """Alpha posterior of every task (estimators with an alpha grid only)."""
        posterior = getattr(self.estimator, "phase_posterior", None)
        if posterior is None:
            raise ValueError(
                f"Expected an estimator with an alpha grid for phase_posteriors, got "
                f"{self.method!r}; use belief.phase_maps"
            )
        return tuple(posterior(self._state, k) for k in range(len(self._models)))

    def _task_index(self, task: str | None) -> int:
        return self.library.index(task or self._belief.task)

    def weight_posterior(self, task: str | None = None, average: bool = True) -> WeightPosterior:
        """Full weight posterior of ``task`` (default the most probable), with its timing.

        Parameters
        ----------
        task : str, optional
        average : bool
            True: a mixture over the whole timing belief, so that
            ``model.predict(t, filter.weight_posterior())`` equals :meth:`predict`. False:
            at the most probable timing only (grid: the MAP alpha, the paper's plug-in;
            kalman: the mean phase and median rate with the marginal weights).
        """
        k = self._task_index(task)
        return self.estimator.weight_posterior(self._state, k, average)

    def predict(
        self,
        t_query: ArrayLike,
        task: str | None = None,
        *,
        average: bool = True,
        full_cov: bool = False,
        include_noise: bool = False,
        min_weight: float = 1e-6,
    ) -> TrajectoryDistribution:
        """Conditioned trajectory distribution of ``task`` (default the most probable).

        Parameters
        ----------
        t_query : array_like, shape (n_steps,)
            Seconds since onset.
        task : str, optional
        average : bool
            Integrate the timing uncertainty (a moment-matched mixture over the phase map's
            components), so bands widen when the timing is uncertain; False predicts at the
            most probable timing (see :meth:`weight_posterior`).
        full_cov, include_noise, min_weight :
            As in :meth:`InteractionProMP.predict`.
        """
        t_query = check_phase_times(t_query, "t_query")
        k = self._task_index(task)
        return self._models[k].predict(
            t_query,
            self.estimator.weight_posterior(self._state, k, average),
            full_cov=full_cov,
            include_noise=include_noise,
            min_weight=min_weight,
        )

    def predict_robot_mean(
        self, t_query: ArrayLike, task: str | None = None, *, average: bool = True
    ) -> FloatArray:
        """Only the robot mean trajectory, the cheap path for a control loop.

        Parameters
        ----------
        t_query : array_like, shape (n_steps,)
        task : str, optional
        average : bool
            As in :meth:`predict`.

        Returns
        -------
        array, shape (n_steps, n_robot)
            Equal to ``predict(t_query, task, average=average, min_weight=0).robot.mean``.
        """
        t_query = check_phase_times(t_query, "t_query")
        k = self._task_index(task)
        return self.estimator.robot_mean(self._state, k, t_query, average)

    def final_pose(self, task: str | None = None, **kwargs: bool) -> TrajectoryDistribution:
        """Distribution of every DoF at the end of the movement (phase 1), one step.

        Independent of the timing (every time map reaches phase 1); e.g.
        ``filter.final_pose().robot.mean[0]`` is the robot's final joint mean. ``kwargs`` as
        in :meth:`InteractionProMP.predict_phase`.
        """
        k = self._task_index(task)
        post = self.estimator.weight_posterior(self._state, k, True)
        return self._models[k].final_pose(post, **kwargs)

    # --------------------------------------------------------------- history
    def history(self) -> FilterHistory:
        """Every sample and belief so far, as arrays (requires ``record=True``)."""
        if not self.record:
            raise ValueError(
                "Expected an OnlineFilter created with record=True to return a history"
            )
        names = self.library.names
        rows = self._records

        def column(get: Any) -> FloatArray:
            return np.array([[get(b, n) for n in names] for _, _, b in rows]).reshape(
                len(rows), len(names)
            )

        return FilterHistory(
            names=names,
            t=np.array([r[0] for r in rows]),
            y=np.array([r[1] for r in rows]).reshape(len(rows), self.n_human),
            probabilities=np.exp(
                np.array([b.log_probabilities for _, _, b in rows]).reshape(len(rows), len(names))
            ),
            alpha=column(lambda b, n: b.alpha[n].value),
            alpha_std=column(lambda b, n: b.alpha[n].std),
            phase=column(lambda b, n: b.phase[n].value),
            phase_std=column(lambda b, n: b.phase[n].std),
            method=self.method,
        )


#: Largest per-step covariance storage :func:`filter_session` keeps by default (bytes).
MAX_COV_BYTES = 2**30


def check_session(library: TaskLibrary, session: Session) -> None:
    """Refuse a session the library's estimators cannot take (types, DoFs, times < 0)."""
    if not isinstance(library, TaskLibrary):
        raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
    if not isinstance(session, Session):
        raise TypeError(f"Expected session as a Session, got {type(session).__name__}")
    if session.n_human != library.n_human:
        raise ValueError(
            f"Expected a session with {library.n_human} human DoFs (the library's), got "
            f"{session.n_human}"
        )
    if session.n_samples and session.t[0] < 0:
        raise ValueError(f"Expected session times >= 0 (since onset), got {session.t[0]:.6g}")


def filter_session(
    library: TaskLibrary,
    session: Session,
    method: str = "kalman",
    *,
    progress: bool = False,
    keep_cov: bool | None = None,
    **options: Any,
) -> FilterResult:
    """Run an estimator over a recorded session and keep every step.

    Parameters
    ----------
    library : TaskLibrary
    session : Session
        Samples in time order; ``session.t`` is seconds since onset.
    method : str
        A registered estimator (as in :class:`OnlineFilter`).
    progress : bool
        Show a progress bar (tqdm).
    keep_cov : bool, optional
        Keep the state covariance of every step (``predicted_cov``, ``filtered_cov``).
        Default: when they take at most ``MAX_COV_BYTES`` (1 GiB); a longer session keeps
        none (they are None) and warns, so a 10^5-sample session does not exhaust memory.
    **options
        The estimator's settings (as in :class:`OnlineFilter`).

    Returns
    -------
    FilterResult
        Predicted and filtered moments and log-evidence increments of every step; equal
        to feeding the samples one by one to an :class:`OnlineFilter`.
    """
    check_session(library, session)
    models = tuple(library[name] for name in library.names)
    est = make_estimator(method, models, **options)
    state = est.init()
    n, K = session.n_samples, len(models)
    mean0, _ = est.moments(state)
    shape = (n, K, mean0.shape[1])
    cov_bytes = 2 * n * K * mean0.shape[1] ** 2 * 8
    if keep_cov is not None and not isinstance(keep_cov, bool):
        raise TypeError(f"Expected keep_cov as True, False or None, got {keep_cov!r}")
    if keep_cov is None:
        keep_cov = cov_bytes <= MAX_COV_BYTES
        if not keep_cov:
            warnings.warn(
                f"filter_session keeps no per-step covariances: they would take "
                f"{cov_bytes / 2**30:.1f} GiB for {n} samples; pass keep_cov=True to keep them",
                UserWarning,
                stacklevel=2,
            )
    n_state = mean0.shape[1]
    means = {key: np.empty(shape) for key in ("predicted_mean", "filtered_mean")}
    covs = {
        key: np.empty(shape + (n_state,)) if keep_cov else None
        for key in ("predicted_cov", "filtered_cov")
    }
    stats = {key: np.empty((n, K)) for key in ("inc", "logp", "z", "z_std", "a", "a_std")}
    evidence = est.log_evidence(state)
    steps = range(n)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="filtering", unit="sample")
    for j in steps:
        t = float(session.t[j])
        state = est.predict(state, t)
        for when in ("predicted", "filtered"):
            if when == "filtered":
                state = est.update(state, t, session.y[j])
            mean, cov = est.moments(state)
            means[f"{when}_mean"][j] = mean
            if keep_cov:
                covs[f"{when}_cov"][j] = cov
        new_evidence = est.log_evidence(state)
        stats["inc"][j], evidence = new_evidence - evidence, new_evidence
        stats["logp"][j] = log_normalize(est.task_scores(state) + library.log_prior)
        for k in range(K):
            pm = est.phase_map(state, k)
            stats["z"][j, k], stats["z_std"][j, k] = pm.phase(t)
            stats["a"][j, k], stats["a_std"][j, k] = pm.alpha()
    return FilterResult(
        method=est.name,
        names=library.names,
        state_names=est.state_names,
        t=np.array(session.t),
        y=np.array(session.y),
        **means,
        **covs,
        log_evidence_increments=stats["inc"],
        log_probabilities=stats["logp"],
        phase_mean=stats["z"],
        phase_std=stats["z_std"],
        alpha_mean=stats["a"],
        alpha_std=stats["a_std"],
    )
