"""A small seeded 3-task dataset with a stand-in robot (no physics engine needed).

The robot's 7 joint angles move with a minimum-jerk profile from a home pose to a goal
pose that depends linearly on where the person's hand ends, so robot and human DoFs are
correlated the way an Interaction ProMP needs. ``phasefilter.sim.arm`` replaces the
linear map by inverse kinematics of a real 7-DoF model.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.model.demonstration import Demonstration
from phasefilter.sim.human import (
    ASSEMBLY_TASKS,
    TimeWarp,
    constant_speed,
    minimum_jerk,
    sample_human_trial,
)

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
    q_goal_mean, sensitivity = _robot_map(name) if name in ASSEMBLY_TASKS else (None, None)

    def goal_pose(hand_goal: FloatArray, wrist: FloatArray) -> FloatArray:
        return q_goal_mean + sensitivity @ (hand_goal - ASSEMBLY_TASKS[name].goal)

    return paired_trial(name, rng, goal_pose, HOME, duration, warp, rate_hz)


def paired_trial(
    name: str,
    rng: np.random.Generator,
    goal_pose: Callable[[FloatArray, FloatArray], FloatArray],
    home: FloatArray,
    duration: float | None = None,
    warp: TimeWarp = constant_speed,
    rate_hz: float = 50.0,
) -> Demonstration:
    """A human trial of task ``name`` and a robot moving from ``home`` to its goal pose.

    The robot follows the person's minimum-jerk progress (and time warp), so both start and
    arrive together, sampled at the same times.

    Parameters
    ----------
    name : str
        One of ``ASSEMBLY_TASKS``.
    rng : numpy.random.Generator
    goal_pose : callable
        ``goal_pose(sampled_goal, wrist)`` -> robot goal joints (7,), given the sampled
        handover point (3,) and the wrist trajectory (n_steps, 3).
    home : array, shape (7,)
    duration : float, optional
        Seconds; default ``NOMINAL_DURATION`` times a factor drawn from ``SPEED_RANGE``.
    warp : callable
    rate_hz : float
    """
    if name not in ASSEMBLY_TASKS:
        raise ValueError(f"Unknown task {name!r}; expected one of {list(ASSEMBLY_TASKS)}")
    if duration is None:
        duration = NOMINAL_DURATION * rng.uniform(*SPEED_RANGE)
    t, wrist, goal = sample_human_trial(ASSEMBLY_TASKS[name], rng, duration, rate_hz, warp)
    q_goal = goal_pose(goal, wrist)
    progress = minimum_jerk(warp(t / duration))[:, None]
    return Demonstration(t, wrist, home + progress * (q_goal - home))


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


def warped_demos(
    rng: np.random.Generator, n_demos: int = 24, n_steps: int = 120, warp_std: float = 0.06
) -> tuple[list[Demonstration], list[FloatArray]]:
    """Demonstrations of one shape, each run through its own known monotone time warp.

    Demonstration m has the phase ``z = tau + a_m sin(pi tau)`` (``tau = t / D_m``,
    ``a_m ~ N(0, warp_std^2)`` clipped to stay monotone), a small amplitude variation and
    2 mm noise: three human and two robot DoFs.

    Returns
    -------
    demos : list of Demonstration
    phases : list of array, shape (n_steps,)
        The generating phase of every sample.
    """
    demos, phases = [], []
    for _ in range(n_demos):
        duration = rng.uniform(1.5, 2.5)
        t = np.linspace(0.0, duration, n_steps)
        tau = t / duration
        a = float(np.clip(rng.normal(0.0, warp_std), -0.3, 0.3))
        z = tau + a * np.sin(np.pi * tau)
        amp = 1.0 + rng.normal(0.0, 0.05, 3)
        human = 0.2 * amp * np.stack(
            [np.sin(2 * np.pi * z), np.cos(3 * np.pi * z), z**2], axis=1
        ) + rng.normal(0.0, 0.002, (n_steps, 3))
        robot = 0.5 * np.stack([np.cos(2 * np.pi * z), np.sin(np.pi * z)], axis=1)
        robot = robot + rng.normal(0.0, 0.002, (n_steps, 2))
        demos.append(Demonstration(t, human, robot))
        phases.append(z)
    return demos, phases
