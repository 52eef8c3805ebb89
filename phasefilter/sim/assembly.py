"""The toolbox-assembly dataset: synthetic human wrist motion paired with 7-DoF arm motion.

For every human trial the arm's demonstration runs from its home pose to an inverse-
kinematics solution that puts the end effector at the handover point, the person's final
wrist position (a hand that ends beyond the arm's reach gets the nearest reachable pose),
with the same minimum-jerk progress (and time warp) as the person, sampled at the same
50 Hz times. Robot joints therefore correlate with where the person goes.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from phasefilter.model.demonstration import Demonstration
from phasefilter.sim.arm import ArmSimulator
from phasefilter.sim.human import TimeWarp, constant_speed
from phasefilter.sim.synthetic import DEFAULT_COUNTS, paired_trial


def assembly_trial(
    sim: ArmSimulator,
    name: str,
    rng: np.random.Generator,
    duration: float | None = None,
    warp: TimeWarp = constant_speed,
    rate_hz: float = 50.0,
) -> Demonstration:
    """One paired human / arm trial of task ``name``.

    Parameters
    ----------
    sim : ArmSimulator
        Used for inverse kinematics only.
    name : str
        One of ``ASSEMBLY_TASKS``.
    rng : numpy.random.Generator
    duration : float, optional
        Seconds; default ``NOMINAL_DURATION`` (3 s) times a factor from ``SPEED_RANGE``
        (0.6 to 1.6).
    warp : callable
        Time warp of the movement (shared by person and arm).
    rate_hz : float

    Returns
    -------
    Demonstration with human (n_steps, 3) wrist XYZ in metres and robot (n_steps, 7)
    joint angles in radians.
    """

    def goal_pose(goal: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        return sim.solve_ik(wrist[-1], on_unreachable="nearest").q

    return paired_trial(name, rng, goal_pose, sim.home, duration, warp, rate_hz)


def make_assembly_dataset(
    seed: int = 0,
    counts: Mapping[str, int] | None = None,
    sim: ArmSimulator | None = None,
) -> dict[str, list[Demonstration]]:
    """The default dataset: 15 / 20 / 13 demonstrations, seeded and deterministic.

    Parameters
    ----------
    seed : int
    counts : mapping task name -> number of demonstrations, optional
    sim : ArmSimulator, optional
        Reused for the inverse kinematics; a temporary one is made otherwise.

    Returns
    -------
    dict task name -> list of Demonstration
    """
    counts = dict(DEFAULT_COUNTS if counts is None else counts)
    rng = np.random.default_rng(seed)
    own = sim is None
    sim = ArmSimulator() if sim is None else sim
    try:
        return {
            name: [assembly_trial(sim, name, rng) for _ in range(n)] for name, n in counts.items()
        }
    finally:
        if own:
            sim.close()
