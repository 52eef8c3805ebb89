"""The stateful online filter a robot program calls in its control loop.

``OnlineFilter`` is the only mutable object of the package: it holds the current state of
a pure estimator (:mod:`phasefilter.inference`: the recursive alpha grid or the joint
phase-and-weights Kalman bank, chosen by name from a registry) and returns immutable
:class:`Belief` snapshots. It validates samples, keeps time order and records; it never
asks which estimator it drives. A rejected sample leaves it unchanged.
:func:`phasefilter.filter_session` (:mod:`phasefilter.inference.run`) runs an estimator over a
recorded session and keeps every step.
"""

from __future__ import annotations

import csv
import io as stdio
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core import archive
from phasefilter._core import reprs as _repr
from phasefilter._core.deprecation import renamed_method
from phasefilter._core.types import FloatArray
from phasefilter._core.validation import (
    check_float_array,
    check_magnitude,
    check_phase_times,
    check_scalar,
)
from phasefilter.inference.belief import Belief
from phasefilter.inference.grid.posterior import (
    EARLY_CLOCK_HINT,
    AlphaPosterior,
    demonstrated_speeds,
    warn_if_at_grid_edge,
    warn_if_beyond_speeds,
)
from phasefilter.inference.protocol import DEFAULT_METHOD, make_estimator, options_of
from phasefilter.inference.task_posterior import DEFAULT_AVERAGE
from phasefilter.io.session import Session, SessionRecorder
from phasefilter.model.library import TaskModels, check_time_base, warn_if_out_of_range
from phasefilter.model.posterior import WeightPosterior

#: The gate warning needs more than this many gated samples (and half of all).
GATE_WARN_AFTER = 10
#: A gap between two samples longer than this many times the longest task's nominal
#: duration draws a warning (the filter bridges it with its prior; a jumped clock wants a reset).
GAP_WARN_DURATIONS = 10.0
#: Fewer alpha nodes than this make the grid's stds unreliable (a warning at construction).
MIN_HONEST_N_ALPHA = 5
#: Every estimator has its speed checked every this many samples.
SPEED_CHECK_EVERY = 10
#: ... once the most probable task has at least this probability. While the person rests
#: before the movement, every task explains the samples as a very slow movement: on a
#: clock started 1.2 s early the mixture warned "slower than every demonstration"
#: (alpha 0.32 +- 0.09, truth 0.73) and the Kalman filter warned about a task that was not
#: the person's, and the warning, spent, could not fire later.
SPEED_CHECK_PROBABILITY = 0.9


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

    def to_csv(self, path: str | os.PathLike[str], robot: ArrayLike | None = None) -> Path:
        """Write the beliefs as a CSV table (atomically); returns the path written.

        Columns: ``t``, ``p_<task>`` per task, then per task ``phase_<task>``,
        ``phase_std_<task>``, ``alpha_<task>``, ``alpha_std_<task>``, then ``robot_<i>`` when
        ``robot`` (array, shape (n_samples, n_robot): e.g. the predicted robot joint means at
        each sample) is given; 6 significant digits.
        """
        names = list(self.names)
        if robot is not None:
            robot = check_float_array(robot, "robot", ndim=2)
            if robot.shape[0] != self.t.size:
                raise ValueError(
                    f"Expected robot with {self.t.size} rows (one per sample), got {robot.shape}"
                )
        n_robot = 0 if robot is None else robot.shape[1]
        text = stdio.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(
            ["t"]
            + [f"p_{n}" for n in names]
            + [f"{q}_{n}" for n in names for q in ("phase", "phase_std", "alpha", "alpha_std")]
            + [f"robot_{i}" for i in range(n_robot)]
        )
        for j in range(self.t.size):
            row = [self.t[j], *self.probabilities[j]]
            for k in range(len(names)):
                row += [self.phase[j, k], self.phase_std[j, k]]
                row += [self.alpha[j, k], self.alpha_std[j, k]]
            if robot is not None:
                row += list(robot[j])
            writer.writerow([f"{v:.6g}" for v in row])
        data = text.getvalue().encode("utf-8")
        return archive.atomic_write(Path(path), lambda handle: handle.write(data))

    def to_session(self, **metadata: Any) -> Session:
        """The recorded samples as a :class:`phasefilter.Session` (e.g. for offline smoothing)."""
        return Session(self.t, self.y, {"filter": self.method, **metadata})


class OnlineFilter:
    """Feed human samples as they arrive; read task, phase, speed and robot prediction.

    Parameters
    ----------
    library : TaskModels
        Task models; they must share one basis (fit them with the same ``n_basis``).
    method : str
        A registered estimator (:func:`phasefilter.inference.estimator_names`; default
        :data:`phasefilter.inference.DEFAULT_METHOD`, ``"mixture"``). ``"mixture"``: a
        Gaussian sum per task over speed hypotheses, a latent onset and two motion models
        (constant speed, a drifting rate), each component the Kalman filter's Gaussian.
        ``"grid"``: the paper's alpha grid, one Gaussian per (task, alpha) updated per
        sample; with ``onset_step=0`` it equals the batch :meth:`TaskLibrary.recognize` on
        all samples so far. ``"kalman"``: the joint phase-and-weights EKF per task, which
        follows speed changes within a movement.
    n_alpha : int, optional
        Alpha nodes per task (grid default 35, mixture 9).
    record : bool
        Keep every sample and belief; :meth:`history` returns them as arrays.
    obs_noise : float or array_like, shape (n_human,), optional
        Sensor noise standard deviation of the stream (DoF units), replacing the one the
        library was fitted with (:meth:`TaskModels.with_sensor_noise`).
    recorder : SessionRecorder, optional
        Every accepted sample is appended (and flushed) to it before the belief is updated,
        so a crash leaves the stream on disk. :meth:`reset` starts a new trial, and with it
        the recording's next segment (:meth:`SessionRecorder.next_segment`); the files are
        in :attr:`recordings`.
    **options
        The estimator's own settings: grid ``widen``, ``rule`` ("plugin" or "marginal");
        kalman ``onset_std``, ``rate_noise``, ``rate_std``; mixture ``onset_step``,
        ``temper``, ``steady``; every one ``temper_tasks`` (default True: the task
        evidence tempered with the library's held-out ``task_time``,
        :mod:`phasefilter.training.task_time`) (:class:`phasefilter.inference.GridBank`,
        :class:`phasefilter.inference.KalmanBank`, :class:`phasefilter.inference.MixtureBank`).
        An option the estimator does not take is a ``TypeError``.
    """

    def __init__(
        self,
        library: TaskModels,
        method: str = DEFAULT_METHOD,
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
        #: The recording's files, one per trial (with a recorder).
        self.recordings = [] if recorder is None else [recorder.path]
        if not isinstance(library, TaskModels):
            raise TypeError(f"Expected library as a TaskLibrary, got {type(library).__name__}")
        if obs_noise is not None:
            library = library.with_sensor_noise(obs_noise)
        self.library = library
        self._models = tuple(library[name] for name in library.names)
        self.estimator = make_estimator(
            method, self._models, **options_of({"n_alpha": n_alpha, **options})
        )
        self.method = self.estimator.name
        #: The estimator's alpha posterior on its grid, where it has one (the edge check).
        self._alpha_posterior = getattr(self.estimator, "alpha_posterior", None)
        #: Each task's demonstrated speeds (the speed warning, every estimator).
        self._speeds = [demonstrated_speeds(m) for m in self._models]
        # an estimator without a latent onset reads a rest before the movement as slowness
        prior = getattr(self.estimator, "onset_prior", None)
        self._slow_hint = "" if prior is not None and prior.latent else EARLY_CLOCK_HINT
        self.record = bool(record)
        self._gap_limit = GAP_WARN_DURATIONS * max(m.duration for m in self._models)
        n_nodes = getattr(self.estimator, "n_alpha", None)
        if isinstance(n_nodes, int) and n_nodes < MIN_HONEST_N_ALPHA:
            warnings.warn(
                f"n_alpha={n_nodes} alpha nodes are too few for honest stds (the truth can lie "
                f"many stds from the estimate between two nodes); use n_alpha >= "
                f"{MIN_HONEST_N_ALPHA} (the defaults are 35 for the grid and 9 for the mixture)",
                UserWarning,
                stacklevel=2,
            )
        self.reset()

    def __repr__(self) -> str:
        return (
            f"OnlineFilter({self.estimator!r}, tasks={list(self.library.names)}, "
            f"n_samples={self._n_samples}, t={self._t:.4g} s)"
        )

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget every sample (and the recorded history): a new trial starts.

        With a recorder that holds samples, the recording moves on to its next segment, so
        the new trial's times (from 0 again) are recorded too.
        """
        if self.recorder is not None and self.recorder.n_samples:
            self.recorder = self.recorder.next_segment()
            self.recordings.append(self.recorder.path)
        self._state = self.estimator.init()
        self._t = 0.0
        self._n_samples = 0
        self._range_checked = False  # the units check runs on the first seen sample
        self._edge_warned = False  # the grid-edge warning fires once per stream
        self._speed_warned = False  # and the beyond-the-demonstrations one
        self._gate_warned = False  # so does the warning that most samples are gated
        self._gap_warned = False  # and the one on a long gap between samples
        self._records: list[FloatArray] = []  # one row per sample (see _record_row)
        self._belief = self._make_belief(self._state, 0)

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
            Seconds on the stream's clock, >= 0 and not before the previous sample: since the
            movement's onset, or earlier for the default grid, whose onset is latent.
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
        check_magnitude(y, "y")
        if self._n_samples == 0:
            check_time_base(self.library, np.array([t]))  # raises on a wall clock
        if not self._range_checked and not np.isnan(y).all():
            self._range_checked = warn_if_out_of_range(self.library, y[None, :]) or True
        gap = t - self._t if self._n_samples else 0.0
        if not self._gap_warned and gap > self._gap_limit:
            self._gap_warned = True
            warnings.warn(
                f"{gap:.4g} s since the previous sample (at {self._t:.4g} s), far longer than "
                f"any task ({self._gap_limit / GAP_WARN_DURATIONS:.3g} s): the filter bridges "
                "the gap with its prior; if the clock jumped or a new trial began, call reset()",
                UserWarning,
                stacklevel=2,
            )
        state = self.estimator.update(self._state, t, y)
        belief = self._make_belief(state, self._n_samples + 1)
        if np.isnan(belief.log_probabilities).any():
            raise ValueError(
                f"The sample at t = {t:.6g} makes the task probabilities undefined (NaN); "
                "the filter is unchanged"
            )
        if self.recorder is not None:  # on disk before the belief changes
            self.recorder.append(t, y)
        self._state, self._t = state, t
        self._n_samples += 1
        self._belief = belief
        if not self._gate_warned and state.n_outliers > max(GATE_WARN_AFTER, self._n_samples // 2):
            self._gate_warned = True
            warnings.warn(
                f"{state.n_outliers} of {self._n_samples} samples were outliers for every task "
                "(kept out by the gate): is the stream in the demonstrations' frame and units? "
                "(gate=0 switches the gate off)",
                UserWarning,
                stacklevel=2,
            )
        if not self._edge_warned and self._alpha_posterior is not None:
            k = belief.index()
            post = self._alpha_posterior(state, k)
            self._edge_warned = warn_if_at_grid_edge(
                belief.names[k], post, stacklevel=3, slow_hint=self._slow_hint
            )
        if not self._speed_warned and self._n_samples % SPEED_CHECK_EVERY == 0:
            k = belief.index()
            name = belief.names[k]
            recognised = belief.probabilities[name] >= SPEED_CHECK_PROBABILITY
            self._speed_warned = recognised and warn_if_beyond_speeds(
                name, belief._alpha_of(k), *self._speeds[k], stacklevel=3, slow_hint=self._slow_hint
            )
        if self.record:
            self._records.append(self._record_row(t, y, belief))
        return self._belief

    def _make_belief(self, state: Any, n_samples: int) -> Belief:
        return Belief.from_state(
            self.estimator, state, self.library.names, self.library.log_prior, n_samples
        )

    # --------------------------------------------------------------- beliefs
    def alpha_posteriors(self) -> tuple[AlphaPosterior, ...]:
        """Alpha posterior of every task on its grid (estimators with an alpha grid only)."""
        posterior = self._alpha_posterior
        if posterior is None:
            raise ValueError(
                f"Expected an estimator with an alpha grid for alpha_posteriors, got "
                f"{self.method!r}; use belief.phase_maps"
            )
        return tuple(posterior(self._state, k) for k in range(len(self._models)))

    #: The former name of :meth:`alpha_posteriors`, with a warning.
    phase_posteriors = renamed_method("alpha_posteriors", "phase_posteriors")

    def _task_index(self, task: str | None) -> int:
        return self._belief.index(task)

    def weight_posterior(
        self, task: str | None = None, average: bool = DEFAULT_AVERAGE
    ) -> WeightPosterior:
        """The latest belief's :meth:`~Belief.weight_posterior`."""
        return self._belief.weight_posterior(task, average)

    def predict(self, t_query: ArrayLike, task: str | None = None, **kwargs: Any) -> Any:
        """The latest belief's :meth:`~Belief.predict` (same arguments and defaults)."""
        return self._belief.predict(check_phase_times(t_query, "t_query"), task, **kwargs)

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

    def final_pose(self, task: str | None = None, **kwargs: Any) -> Any:
        """The latest belief's :meth:`~Belief.final_pose`."""
        return self._belief.final_pose(task, **kwargs)

    # --------------------------------------------------------------- history
    def _record_row(self, t: float, y: FloatArray, belief: Belief) -> FloatArray:
        """``[t, y, p_k, alpha_k, alpha_std_k, phase_k, phase_std_k]``: what a history keeps.

        The belief itself is not kept (it holds the estimator state: megabytes per sample
        for the grid); these numbers are a few hundred bytes.
        """
        names = belief.names
        alpha = [belief.alpha[n] for n in names]
        phase = [belief.phase(task=n) for n in names]
        return np.concatenate(
            [
                [t],
                y,
                np.exp(belief.log_probabilities),
                [a.value for a in alpha],
                [a.std for a in alpha],
                [z.value for z in phase],
                [z.std for z in phase],
            ]
        )

    def history(self) -> FilterHistory:
        """Every sample and belief so far, as arrays (requires ``record=True``)."""
        if not self.record:
            raise ValueError(
                "Expected an OnlineFilter created with record=True to return a history"
            )
        K, P = len(self.library.names), self.n_human
        table = np.array(self._records).reshape(len(self._records), 1 + P + 5 * K)
        part = [table[:, 1 + P + i * K : 1 + P + (i + 1) * K] for i in range(5)]
        return FilterHistory(
            names=self.library.names,
            t=table[:, 0].copy(),
            y=table[:, 1 : 1 + P].copy(),
            probabilities=part[0].copy(),
            alpha=part[1].copy(),
            alpha_std=part[2].copy(),
            phase=part[3].copy(),
            phase_std=part[4].copy(),
            method=self.method,
        )
