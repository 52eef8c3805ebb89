"""A small seeded 3-task dataset with a stand-in robot (no physics engine needed).

The robot's 7 joint angles move with a minimum-jerk profile from a home pose to a goal
pose that depends linearly on where the person's hand ends, so robot and human DoFs are
correlated the way an Interaction ProMP needs. ``phasefilter.sim.arm`` replaces the
linear map by inverse kinematics of a real 7-DoF model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from phasefilter.demos import Demonstration
from phasefilter.sim.human import (
    ASSEMBLY_TASKS,
    TimeWarp,
    constant_speed,
    minimum_jerk,
    sample_human_trial,
)

FloatArray = NDArray[np.float64]

NOMINAL_DURATION = 3.0
SPEED_RANGE = (0.6, 1.6)
DEFAULT_COUNTS = {"plate_handover": 15, "screw_handover": 20, "hold_screwdriver": 13}
HOME = np.array([0.0, 0.3, 0.0, -1.4, 0.0, 1.2, 0.0])


def _robot_map(name: str) -> tuple[FloatArray, FloatArray]:
    """Task-specific goal pose (7,) and sensitivity to the hand goal (7, 3), deterministic."""
    seed = sum(ord(c) for c in name)
    rng = np.random.default_rng(seed)
    return HOME + rng.uniform(-0.8, 0.8, 7), rng.normal(0.0, 1.5, (7, 3))


def toy_trial(
    name: str,
    rng: np.random.Generator,
    duration: float | None = None,
    warp: TimeWarp = constant_speed,
    rate_hz: float = 50.0,
) -> Demonstration:
    """One synthetic trial of task ``name`` (one of ``ASSEMBLY_TASKS``).

    Parameters
    ----------
    name : str
    rng : numpy.random.Generator
    duration : float, optional
        Seconds; default ``NOMINAL_DURATION`` times a factor drawn from ``SPEED_RANGE``.
    warp : callable
        Time warp of the human motion (see :func:`phasefilter.sim.human.random_time_warp`);
        the robot demonstration follows the same warp.
    rate_hz : float

    Returns
    -------
    Demonstration with human (n_steps, 3) in metres and robot (n_steps, 7) in radians.
    """
    if name not in ASSEMBLY_TASKS:
        raise ValueError(f"Unknown task {name!r}; expected one of {list(ASSEMBLY_TASKS)}")
    if duration is None:
        duration = NOMINAL_DURATION * rng.uniform(*SPEED_RANGE)
    task = ASSEMBLY_TASKS[name]
    t, wrist, goal = sample_human_trial(task, rng, duration, rate_hz, warp)
    q_goal_mean, sensitivity = _robot_map(name)
    q_goal = q_goal_mean + sensitivity @ (goal - task.goal)
    progress = minimum_jerk(warp(t / duration))[:, None]
    robot = HOME + progress * (q_goal - HOME)
    return Demonstration(t, wrist, robot)


def make_toy_dataset(
    rng: np.random.Generator,
    counts: Mapping[str, int] | None = None,
    names: Sequence[str] | None = None,
) -> dict[str, list[Demonstration]]:
    """Seeded demonstrations for the three assembly tasks (15 / 20 / 13 by default).

    Returns
    -------
    dict task name -> list of Demonstration
    """
    counts = dict(DEFAULT_COUNTS if counts is None else counts)
    names = list(counts) if names is None else list(names)
    return {name: [toy_trial(name, rng) for _ in range(counts[name])] for name in names}


def delay_onset(demo: Demonstration, delay: float) -> Demonstration:
    """The same trial seen by a clock that started ``delay`` seconds before the onset.

    Rest samples (the first human and robot pose) are prepended at the trial's own sample
    spacing, so at observation time ``tau`` the true time since onset is ``tau - delay``.

    Parameters
    ----------
    demo : Demonstration
    delay : float >= 0
        Seconds.
    """
    if delay < 0 or not np.isfinite(delay):
        raise ValueError(f"Expected delay >= 0 seconds, got {delay}")
    dt = float(np.median(np.diff(demo.t)))
    n_rest = int(round(delay / dt))
    t_rest = np.arange(n_rest) * dt
    shift = n_rest * dt
    return Demonstration(
        np.concatenate([t_rest, demo.t + shift]),
        np.vstack([np.repeat(demo.human[:1], n_rest, axis=0), demo.human]),
        np.vstack([np.repeat(demo.robot[:1], n_rest, axis=0), demo.robot]),
    )
