"""Demonstration containers (SPEC section 1)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.validation import check_float_array

#: A demonstration longer than this (seconds) is probably timed in milliseconds.
LONG_DEMONSTRATION_S = 600.0


@dataclass(frozen=True, slots=True)
class Demonstration:
    """One recorded trial of one task.

    Parameters
    ----------
    t : array_like, shape (n_steps,)
        Seconds, strictly increasing. If ``t[0] != 0`` the times are re-based so that
        ``t[0] = 0`` marks the onset of the human movement.
    human : array_like, shape (n_steps, n_human)
        Observed human DoFs (e.g. wrist XYZ in metres). Must be finite.
    robot : array_like, shape (n_steps, n_robot) or None
        Robot DoFs (e.g. joint angles in radians). ``None`` or zero columns gives a plain
        ProMP over the human DoFs only.

    Raises
    ------
    ValueError
        On NaN or inf, non-increasing or duplicate times, mismatched lengths or fewer than
        two samples.
    """

    t: NDArray[np.float64]
    human: NDArray[np.float64]
    robot: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        t = check_float_array(self.t, "t", ndim=1)
        if t.shape[0] < 2:
            raise ValueError(f"Expected t with at least 2 samples, got {t.shape[0]}")
        steps = np.diff(t)
        if (steps <= 0).any():
            bad = int(np.argmax(steps <= 0))
            raise ValueError(
                "Expected t strictly increasing, got "
                f"t[{bad}] = {float(t[bad]):.6g} followed by t[{bad + 1}] = {float(t[bad + 1]):.6g}"
            )
        human = check_float_array(self.human, "human", ndim=2)
        if human.shape[0] != t.shape[0]:
            raise ValueError(
                f"Expected human with shape ({t.shape[0]}, n_human) to match t, got {human.shape}"
            )
        if human.shape[1] < 1:
            raise ValueError("Expected human with at least one DoF, got 0 columns")
        if self.robot is None:
            robot = np.zeros((t.shape[0], 0))
        else:
            robot = check_float_array(self.robot, "robot", ndim=2)
            if robot.shape[0] != t.shape[0]:
                raise ValueError(
                    f"Expected robot with shape ({t.shape[0]}, n_robot) to match t, "
                    f"got {robot.shape}"
                )
        t = t - t[0]
        for name, arr in (("t", t), ("human", human), ("robot", robot)):
            arr = np.array(arr, dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        return (
            f"Demonstration(n_steps={self.n_steps}, duration={self.duration:.4g} s, "
            f"n_human={self.n_human}, n_robot={self.n_robot})"
        )

    @property
    def n_steps(self) -> int:
        """Number of samples T."""
        return int(self.t.shape[0])

    @property
    def n_human(self) -> int:
        """Number of human DoFs P."""
        return int(self.human.shape[1])

    @property
    def n_robot(self) -> int:
        """Number of robot DoFs Q (may be 0)."""
        return int(self.robot.shape[1])

    @property
    def duration(self) -> float:
        """Duration D_i in seconds (``t[-1]``)."""
        return float(self.t[-1])

    @property
    def phase(self) -> NDArray[np.float64]:
        """Normalised phase ``z = t / D_i``, array shape (n_steps,)."""
        return self.t / self.t[-1]

    @property
    def dofs(self) -> NDArray[np.float64]:
        """Human and robot DoFs side by side, array shape (n_steps, n_human + n_robot)."""
        return np.hstack([self.human, self.robot])


def check_demonstrations(demos: Any, name: str = "demos", minimum: int = 2) -> list[Demonstration]:
    """Check a sequence of demonstrations of one task with consistent DoF counts."""
    if isinstance(demos, Demonstration) or not hasattr(demos, "__iter__"):
        raise TypeError(
            f"Expected {name} as a sequence of Demonstration, got {type(demos).__name__}"
        )
    demos = list(demos)
    for i, demo in enumerate(demos):
        if not isinstance(demo, Demonstration):
            raise TypeError(
                f"Expected {name}[{i}] to be a Demonstration, got {type(demo).__name__}"
            )
    if len(demos) < minimum:
        raise ValueError(f"Expected at least {minimum} demonstrations in {name}, got {len(demos)}")
    longest = max(demo.duration for demo in demos)
    if longest > LONG_DEMONSTRATION_S:
        warnings.warn(
            f"A demonstration in {name} lasts {longest:.4g} s; are its times in milliseconds? "
            "Demonstration times are seconds",
            UserWarning,
            stacklevel=3,
        )
    p, q = demos[0].n_human, demos[0].n_robot
    for i, demo in enumerate(demos):
        if (demo.n_human, demo.n_robot) != (p, q):
            raise ValueError(
                f"Expected every demonstration in {name} with (n_human, n_robot) = ({p}, {q}), "
                f"got ({demo.n_human}, {demo.n_robot}) at index {i}"
            )
    return demos
