"""Joint speed and acceleration limits of the simulated arm, and a limited joint follower.

Limits used (:data:`IIWA14`), per joint A1..A7:

- speed: 85, 85, 100, 75, 130, 135, 135 deg/s, the KUKA LBR iiwa 14 R820 data sheet (the
  table of axis data in KUKA's LBR iiwa brochure; Drake's iiwa description quotes it). The
  pybullet_data model is that arm's geometry; its URDF gives 10 rad/s for every joint, a
  placeholder 4-8 times the real arm's speed, so the data sheet is used wherever it is the
  tighter of the two (:func:`arm_limits`);
- acceleration: 8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72 rad/s^2. The data sheet gives
  none and the URDF neither; these are the averages measured on an iiwa 14 by C. Larsen
  (Chalmers master's thesis, 2019, table 4), as used by Drake.

:class:`JointFollower` moves a commanded joint vector towards a target as fast as those
limits allow, braking in time (per joint: the bang-bang profile, the time-optimal motion
under box limits on speed and acceleration), and says when it had to limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array, check_scalar


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Per-joint limits of an arm.

    Attributes
    ----------
    velocity : array, shape (n_joints,)
        Largest joint speed (rad/s), > 0.
    acceleration : array, shape (n_joints,)
        Largest joint acceleration (rad/s^2), > 0.
    source : str
        Where the numbers come from.
    """

    velocity: FloatArray
    acceleration: FloatArray
    source: str = ""

    def __post_init__(self) -> None:
        v = check_float_array(self.velocity, "velocity", ndim=1)
        a = check_float_array(self.acceleration, "acceleration", ndim=1)
        if v.shape != a.shape or (v <= 0).any() or (a <= 0).any():
            raise ValueError(
                "Expected velocity and acceleration limits > 0 of one length, got "
                f"{v.tolist()} and {a.tolist()}"
            )
        for name, arr in (("velocity", v), ("acceleration", a)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        speed = ", ".join(f"{v:.0f}" for v in np.degrees(self.velocity))
        accel = ", ".join(f"{a:.3g}" for a in self.acceleration)
        return f"JointLimits(speed=[{speed}] deg/s, acceleration=[{accel}] rad/s^2)"

    def scaled(self, factor: float) -> JointLimits:
        """Both limits times ``factor`` (> 0), e.g. a collaborative speed reduction."""
        factor = check_scalar(factor, "factor", 0.0, strict_min=True)
        return JointLimits(
            self.velocity * factor, self.acceleration * factor, f"{self.source} x {factor:g}"
        )

    def min_time(self, start: ArrayLike, goal: ArrayLike) -> float:
        """Shortest time (s) from rest at ``start`` to rest at ``goal`` within the limits.

        Each joint's bang-bang (or trapezoidal) profile; the arm arrives with the slowest.
        """
        d = np.abs(np.asarray(goal, dtype=np.float64) - np.asarray(start, dtype=np.float64))
        v, a = self.velocity, self.acceleration
        triangular = d <= v**2 / a  # never reaches full speed
        t = np.where(triangular, 2.0 * np.sqrt(d / a), d / v + v / a)
        return float(t.max())


IIWA14 = JointLimits(
    np.radians([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]),
    np.array([8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72]),
    "KUKA LBR iiwa 14 R820 data sheet (speed), Larsen 2019 measurements (acceleration)",
)


def arm_limits(urdf_velocity: ArrayLike | None = None) -> JointLimits:
    """The arm's limits: the tighter of the URDF's speed (where given) and the data sheet's."""
    if urdf_velocity is None:
        return IIWA14
    urdf = np.asarray(urdf_velocity, dtype=np.float64)
    given = np.isfinite(urdf) & (urdf > 0)
    velocity = np.where(given, np.minimum(urdf, IIWA14.velocity), IIWA14.velocity)
    return JointLimits(velocity, IIWA14.acceleration, IIWA14.source + "; URDF where tighter")


class JointFollower:
    """Commanded joints that chase a target within speed and acceleration limits.

    Each call of :meth:`step` moves every joint by one control period towards the target.
    The target's own velocity is estimated from its last two values (a change faster than
    the speed limit counts as a jump, velocity zero); the joint then moves at that velocity
    plus the fastest closing speed from which it can still come to rest relative to the
    target (``min(sqrt(2 a_max |g|), |g| / dt)`` for the gap ``g`` in the frame moving with
    the target), within the acceleration and speed limits.
    So a target that moves within the limits is followed exactly, and a jump becomes each
    joint's bang-bang motion (time-optimal under box limits on speed and acceleration).

    Parameters
    ----------
    q0 : array_like, shape (n_joints,)
        Starting command (rad), at rest.
    limits : JointLimits
    dt : float
        Control period (s).
    """

    def __init__(self, q0: ArrayLike, limits: JointLimits, dt: float) -> None:
        self.q = check_float_array(q0, "q0", ndim=1).copy()
        if self.q.shape != limits.velocity.shape:
            raise ValueError(
                f"Expected q0 with shape {limits.velocity.shape} (the limits'), got {self.q.shape}"
            )
        self.limits = limits
        self.dt = check_scalar(dt, "dt", 0.0, strict_min=True)
        self.v = np.zeros_like(self.q)
        self._last_target = self.q.copy()

    def step(self, target: ArrayLike) -> tuple[FloatArray, bool]:
        """Advance one period towards ``target``.

        Returns the new command and whether the limits changed the motion (the command
        could not be at the target after this period).
        """
        target = np.asarray(target, dtype=np.float64)
        v_max, a_max, dt = self.limits.velocity, self.limits.acceleration, self.dt
        v_target = (target - self._last_target) / dt
        v_target = np.where(np.abs(v_target) <= v_max, v_target, 0.0)  # a jump: no velocity
        self._last_target = target.copy()
        wanted = (target - self.q) / dt  # the speed that lands on the target now
        gap = target - v_target * dt - self.q  # in the frame moving with the target
        closing = np.sign(gap) * np.minimum(np.sqrt(2.0 * a_max * np.abs(gap)), np.abs(gap) / dt)
        v_new = np.clip(v_target + closing, self.v - a_max * dt, self.v + a_max * dt)
        v_new = np.clip(v_new, -v_max, v_max)
        limited = bool((np.abs(v_new - wanted) > 1e-9 * (1.0 + np.abs(wanted))).any())
        self.q = self.q + v_new * dt
        self.v = v_new
        return self.q.copy(), limited
