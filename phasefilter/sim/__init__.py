"""Simulation: synthetic human motion (numpy only) and, in ``arm``, a pybullet 7-DoF arm.

Importing this package does not import pybullet; the arm module does, when used.
"""

from phasefilter.sim.human import (
    ASSEMBLY_TASKS,
    HumanTask,
    constant_speed,
    minimum_jerk,
    random_time_warp,
    sample_human_trial,
)
from phasefilter.sim.synthetic import delay_onset, make_toy_dataset, toy_trial

__all__ = [
    "ASSEMBLY_TASKS",
    "HumanTask",
    "constant_speed",
    "delay_onset",
    "make_toy_dataset",
    "minimum_jerk",
    "random_time_warp",
    "sample_human_trial",
    "toy_trial",
]
