"""Synthetic human wrist motion for the toolbox-assembly tasks.

Coordinates are metres in the robot's base frame: the robot stands at the origin facing
+x, the person stands about 1 m in front of it. A wrist path passes smoothly through
task-specific via points (a clamped cubic spline over path progress) and its progress
follows a minimum-jerk profile, so the hand starts and stops at rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_scalar

TimeWarp = Callable[[FloatArray], FloatArray]


def minimum_jerk(u: FloatArray) -> FloatArray:
    """Minimum-jerk progress ``10 u^3 - 15 u^4 + 6 u^5`` of ``u`` in [0, 1] (clipped)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def constant_speed(u: FloatArray) -> FloatArray:
    """The identity time warp: phase equals normalised time."""
    return np.asarray(u, dtype=np.float64)


def random_time_warp(rng: np.random.Generator, strength: float = 0.6) -> TimeWarp:
    """A smooth monotone warp ``z(u) = u + a sin(2 pi u) / (2 pi)`` with ``|a| <= strength``.

    The speed ``dz/du = 1 + a cos(2 pi u)`` changes within the movement by up to
    ``(1 + strength) / (1 - strength)``; ``z(0) = 0`` and ``z(1) = 1``.

    Parameters
    ----------
    rng : numpy.random.Generator
    strength : float in [0, 1)
    """
    strength = check_scalar(strength, "strength", minimum=0.0, maximum=0.95)
    a = rng.uniform(-strength, strength)

    def warp(u: FloatArray) -> FloatArray:
        u = np.asarray(u, dtype=np.float64)
        return u + a * np.sin(2.0 * np.pi * u) / (2.0 * np.pi)

    warp.amplitude = a  # type: ignore[attr-defined]
    return warp


@dataclass(frozen=True, slots=True)
class HumanTask:
    """Geometry of one task's wrist motion.

    Attributes
    ----------
    name : str
    start : array, shape (3,)
        Rest position of the wrist (metres).
    via : array, shape (n_via, 3)
        Intermediate points of the path (metres).
    goal : array, shape (3,)
        Mean final position (the handover point, metres).
    goal_spread : float
        Standard deviation of the goal per axis (metres); via points vary by half of it.
    """

    name: str
    start: FloatArray
    via: FloatArray
    goal: FloatArray
    goal_spread: float = 0.06

    def sample_path(self, rng: np.random.Generator) -> tuple[CubicSpline, FloatArray]:
        """A random path ``s -> xyz`` over progress s in [0, 1], and its goal (3,).

        People head towards where they are going: each via point moves with the goal's
        offset, scaled by how far along the path it lies (its share of the mean chord
        length), plus its own noise of a quarter of the goal spread.
        """
        start = self.start + rng.normal(0.0, 0.01, 3)
        offset = rng.normal(0.0, self.goal_spread, 3)
        mean_points = np.vstack([self.start, self.via, self.goal])
        lengths = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(mean_points, axis=0), axis=1))]
        )
        share = (lengths / lengths[-1])[1:-1, None]
        via = self.via + share * offset + rng.normal(0.0, 0.25 * self.goal_spread, self.via.shape)
        goal = self.goal + offset
        points = np.vstack([start, via, goal])
        chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
        knots = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
        return CubicSpline(knots, points, bc_type="clamped"), goal


ASSEMBLY_TASKS: dict[str, HumanTask] = {
    "plate_handover": HumanTask(
        "plate_handover",
        start=np.array([0.95, -0.25, 0.85]),
        via=np.array([[0.74, -0.27, 1.06]]),
        goal=np.array([0.55, -0.08, 1.02]),
    ),
    "screw_handover": HumanTask(
        "screw_handover",
        start=np.array([0.95, -0.25, 0.85]),
        via=np.array([[1.0, -0.6, 0.7], [0.85, -0.4, 1.05]]),
        goal=np.array([0.68, -0.22, 1.08]),
    ),
    "hold_screwdriver": HumanTask(
        "hold_screwdriver",
        start=np.array([0.95, -0.25, 0.85]),
        via=np.array([[0.92, 0.18, 0.95]]),
        goal=np.array([0.58, 0.28, 0.95]),
    ),
}


def sample_human_trial(
    task: HumanTask,
    rng: np.random.Generator,
    duration: float,
    rate_hz: float = 50.0,
    warp: TimeWarp = constant_speed,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One wrist trajectory of ``task``.

    Parameters
    ----------
    task : HumanTask
    rng : numpy.random.Generator
    duration : float
        Seconds from onset to the end of the movement.
    rate_hz : float
        Sampling rate.
    warp : callable
        Maps normalised time u in [0, 1] to phase z in [0, 1] (monotone); the default is
        constant speed.

    Returns
    -------
    t : array, shape (n_steps,)
        Seconds, ``t[0] = 0`` and ``t[-1] = duration``.
    wrist : array, shape (n_steps, 3)
        Metres.
    goal : array, shape (3,)
        The sampled handover point.
    """
    duration = check_scalar(duration, "duration", 0.0, strict_min=True)
    rate_hz = check_scalar(rate_hz, "rate_hz", 0.0, strict_min=True)
    n_steps = max(int(round(duration * rate_hz)) + 1, 2)
    t = np.linspace(0.0, duration, n_steps)
    path, goal = task.sample_path(rng)
    z = warp(t / duration)
    return t, path(minimum_jerk(z)), goal
