"""Does smoothing a recorded session beat the online filter? Seeded sessions with truth.

Each session is one toy trial of a task (:func:`phasefilter.sim.synthetic.toy_trial`),
seen by the default motion-capture model (5 mm noise, dropouts, occlusion bursts;
:class:`phasefilter.sim.observe.MocapModel`) at 25 Hz, with a random time warp within the
movement and a clock started 0-0.6 s before the onset. The smoother
(:func:`phasefilter.inference.smoother.smooth`, batch) and the online Kalman filter (causal: its
belief right after each sample) are scored against the true phase at every sample and the
true robot joints at mid-session.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.validation import check_choice, check_int
from phasefilter.inference.online import OnlineFilter
from phasefilter.io.session import Session
from phasefilter.sim.human import random_time_warp
from phasefilter.sim.observe import MocapModel
from phasefilter.sim.synthetic import delay_onset, toy_trial
from phasefilter.training.models import TaskLibrary

FloatArray = NDArray[np.float64]

WARP_STRENGTH = 0.6
MAX_DELAY = 0.6  # s
EVERY = 2  # of the 50 Hz trial samples: 25 Hz


@dataclass(frozen=True, slots=True)
class SessionScores:
    """Smoother against online filter on a set of seeded sessions.

    Attributes
    ----------
    method : str
        Smoother method (``"batch"`` or ``"fixed-lag"``).
    smooth_rmse, filter_rmse : arrays, shape (n_sessions,)
        Phase RMSE over every sample of a session.
    smooth_robot, filter_robot : arrays, shape (n_sessions,)
        RMS over the joints of the robot mean error at mid-session (rad).
    smooth_z : array, shape (n_checks,)
        ``(smoothed phase - truth) / std`` at every sample of every session.
    filter_z : array, shape (n_checks,)
        The same for the online filter.
    """

    method: str
    smooth_rmse: FloatArray
    filter_rmse: FloatArray
    smooth_robot: FloatArray
    filter_robot: FloatArray
    smooth_z: FloatArray
    filter_z: FloatArray

    @property
    def smooth_coverage(self) -> float:
        """Fraction of samples with the true phase inside the smoother's +-2 std."""
        return float(np.mean(np.abs(self.smooth_z) <= 2.0))

    @property
    def filter_coverage(self) -> float:
        """The same for the online filter."""
        return float(np.mean(np.abs(self.filter_z) <= 2.0))


def recorded_session(
    library: TaskLibrary, name: str, rng: np.random.Generator
) -> tuple[Session, FloatArray, FloatArray]:
    """One seeded session of task ``name``; also the true phase and robot at its samples.

    Returns
    -------
    session : Session
        Observations and the true robot joints (``session.robot``).
    z_true : array, shape (n_samples,)
    robot_true : array, shape (n_samples, n_robot)
    """
    warp = random_time_warp(rng, WARP_STRENGTH)
    trial = toy_trial(name, rng, warp=warp)
    delay = rng.uniform(0.0, MAX_DELAY)
    seen = delay_onset(trial, delay)
    offset = seen.duration - trial.duration
    t = seen.t[::EVERY]
    y = MocapModel().observe(t, seen.human[::EVERY], rng)
    robot = seen.robot[::EVERY]
    z_true = warp(np.clip((t - offset) / trial.duration, 0.0, 1.0))
    session = Session(t, y, {"task": name, "delay_s": delay}, robot)
    return session, np.asarray(z_true, dtype=np.float64), robot


def compare_with_filter(
    library: TaskLibrary,
    n_sessions: int = 20,
    seed: int = 0,
    method: str = "batch",
    **options: Any,
) -> SessionScores:
    """Smooth ``n_sessions`` seeded sessions (the true task's model) and score both.

    Both estimators use the true task's model alone, so the comparison is about timing and
    weights, not recognition; both get the same ``options`` (Kalman filter options such as
    ``onset_std``).
    """
    from phasefilter.inference.smoother import smooth

    n_sessions = check_int(n_sessions, "n_sessions", minimum=1)
    method = check_choice(method, "method", ("batch", "fixed-lag"))
    rng = np.random.default_rng(seed)
    out: dict[str, list] = {k: [] for k in ("sr", "fr", "sq", "fq", "sz", "fz")}
    for i in range(n_sessions):
        name = library.names[i % len(library)]
        single = TaskLibrary({name: library[name]})
        session, z_true, robot_true = recorded_session(library, name, rng)
        mid = session.n_samples // 2
        result = smooth(single, session, method, **options)
        z, z_std = result.phase(session.t)
        online = OnlineFilter(single, "kalman", **options)
        fz, fz_std = np.empty(session.n_samples), np.empty(session.n_samples)
        for j in range(session.n_samples):
            belief = online.update(session.t[j], session.y[j])
            fz[j], fz_std[j] = belief.phase(task=name)
            if j == mid:
                causal = online.predict(session.t[mid : mid + 1]).robot.mean[0]
        smoothed = result.predict(session.t[mid : mid + 1]).robot.mean[0]
        out["sr"].append(np.sqrt(np.mean((z - z_true) ** 2)))
        out["fr"].append(np.sqrt(np.mean((fz - z_true) ** 2)))
        out["sq"].append(np.sqrt(np.mean((smoothed - robot_true[mid]) ** 2)))
        out["fq"].append(np.sqrt(np.mean((causal - robot_true[mid]) ** 2)))
        out["sz"].append((z - z_true) / np.maximum(z_std, 1e-12))
        out["fz"].append((fz - z_true) / np.maximum(fz_std, 1e-12))
    return SessionScores(
        method,
        np.array(out["sr"]),
        np.array(out["fr"]),
        np.array(out["sq"]),
        np.array(out["fq"]),
        np.concatenate(out["sz"]),
        np.concatenate(out["fz"]),
    )


#: The streaming case: speed warps up to this strength, every 3rd sample of a
#: 50 Hz trial, 10 % of frames dropped, and every second session's clock started 0.3-0.6 s
#: before the onset.
STREAM_WARP = 0.8
STREAM_EVERY = 3
STREAM_DROPOUT = 0.10
STREAM_DELAY = (0.3, 0.6)  # s


def streaming_session(
    name: str, rng: np.random.Generator, early_clock: bool
) -> tuple[Session, FloatArray]:
    """One session of the streaming case and its true phase at every sample."""
    warp = random_time_warp(rng, STREAM_WARP)
    trial = toy_trial(name, rng, warp=warp)
    delay = rng.uniform(*STREAM_DELAY) if early_clock else 0.0
    seen = delay_onset(trial, delay)
    offset = seen.duration - trial.duration
    t = seen.t[::STREAM_EVERY]
    y = MocapModel(dropout=STREAM_DROPOUT).observe(t, seen.human[::STREAM_EVERY], rng)
    z_true = warp(np.clip((t - offset) / trial.duration, 0.0, 1.0))
    session = Session(t, y, {"task": name, "delay_s": delay})
    return session, np.asarray(z_true, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class StreamScores:
    """One smoother method over the streaming sessions, with library defaults.

    Attributes
    ----------
    method : str
    failures : list of str
        One line per session that raised, or whose true task was not smoothed.
    right : array of bool, shape (n_sessions,)
        The smoothed task is the true one.
    rmse : array, shape (n_sessions,)
        Phase RMSE of the true task's smoothed phase (NaN where it failed).
    z : array, shape (n_checks,)
        ``(phase - truth) / std`` of the true task at every sample.
    seconds : array, shape (n_sessions,)
        Wall time of the smoother (the forward pass excluded: it is computed once).
    """

    method: str
    failures: list
    right: NDArray[np.bool_]
    rmse: FloatArray
    z: FloatArray
    seconds: FloatArray

    @property
    def coverage(self) -> float:
        """Fraction of samples with the true phase inside +-2 std."""
        return float(np.mean(np.abs(self.z) <= 2.0))

    @property
    def nees(self) -> float:
        """Mean squared normalised phase error (1 for an honest Gaussian)."""
        return float(np.mean(self.z**2))


def smooth_streams(
    library: TaskLibrary, n_sessions: int, seed: int, methods: tuple[str, ...]
) -> dict[str, StreamScores]:
    """Smooth ``n_sessions`` streaming sessions with the whole library and default settings.

    Every session is filtered once (the Kalman filter, defaults) and that forward pass is
    smoothed by each method; a session counts as a failure if it raises or leaves its true
    task unsmoothed.
    """
    import time

    from phasefilter.inference.run import filter_session
    from phasefilter.inference.smoother import smooth

    n_sessions = check_int(n_sessions, "n_sessions", minimum=1)
    rng = np.random.default_rng(seed)
    out = {m: {"fail": [], "right": [], "rmse": [], "z": [], "sec": []} for m in methods}
    for i in range(n_sessions):
        name = library.names[i % len(library)]
        session, z_true = streaming_session(name, rng, early_clock=bool(i % 2))
        forward = filter_session(library, session, "kalman")
        for method in methods:
            acc = out[method]
            start = time.perf_counter()
            try:
                result = smooth(library, forward, method)
            except Exception as exc:  # a failure is a result here, counted and reported
                acc["fail"].append(f"session {i}: {type(exc).__name__}: {exc}")
                result = None
            acc["sec"].append(time.perf_counter() - start)
            if result is not None and name not in result.tasks:
                acc["fail"].append(f"session {i}: true task not smoothed")
                result = None
            acc["right"].append(result is not None and result.task == name)
            if result is None:
                acc["rmse"].append(np.nan)
                continue
            z, z_std = result.phase(session.t, task=name)
            acc["rmse"].append(np.sqrt(np.mean((z - z_true) ** 2)))
            acc["z"].append((z - z_true) / np.maximum(z_std, 1e-12))
    return {
        m: StreamScores(
            m,
            acc["fail"],
            np.array(acc["right"]),
            np.array(acc["rmse"]),
            np.concatenate(acc["z"]) if acc["z"] else np.zeros(0),
            np.array(acc["sec"]),
        )
        for m, acc in out.items()
    }
