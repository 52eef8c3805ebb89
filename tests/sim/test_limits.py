"""Joint limits and the limited follower: time-optimal jumps, exact tracking, never beyond."""

from __future__ import annotations

import numpy as np
import pytest

from phasefilter.sim.limits import IIWA14, JointFollower, JointLimits, arm_limits

DT = 0.02


def _run(follower, targets):
    q, v, limited = [], [], []
    for target in targets:
        qi, lim = follower.step(target)
        q.append(qi)
        v.append(follower.v.copy())
        limited.append(lim)
    return np.array(q), np.array(v), np.array(limited)


def test_a_jump_takes_the_time_optimal_time_within_the_limits():
    start = np.zeros(7)
    goal = np.array([1.2, -0.8, 0.3, 1.5, -0.05, 2.0, 0.0])
    follower = JointFollower(start, IIWA14, DT)
    q, v, limited = _run(follower, [goal] * 300)
    arrived = np.flatnonzero(np.abs(q - goal).max(axis=1) < 1e-6)[0]
    t_opt = IIWA14.min_time(start, goal)
    assert abs((arrived + 1) * DT - t_opt) <= 3 * DT  # the discrete bang-bang profile
    assert (np.abs(v) <= IIWA14.velocity + 1e-12).all()
    dv = np.diff(np.vstack([np.zeros(7), v]), axis=0)
    assert (np.abs(dv) <= IIWA14.acceleration * DT * (1 + 1e-9)).all()
    np.testing.assert_allclose(q[-1], goal, atol=1e-9)  # no overshoot left, at rest
    assert limited[:arrived].all() and not limited[arrived + 2 :].any()


def test_a_feasible_moving_target_is_followed_exactly():
    t = np.arange(200) * DT
    targets = 0.3 * np.sin(np.outer(t, np.linspace(0.5, 1.5, 7)))  # well within the limits
    follower = JointFollower(targets[0], IIWA14, DT)
    q, _, limited = _run(follower, targets[1:])
    np.testing.assert_allclose(q[5:], targets[6:], atol=1e-6)
    assert limited[5:].mean() == 0.0


def test_min_time_profiles():
    limits = JointLimits([1.0], [2.0])
    assert limits.min_time([0.0], [0.25]) == pytest.approx(2 * np.sqrt(0.25 / 2.0))  # triangle
    assert limits.min_time([0.0], [2.0]) == pytest.approx(2.0 / 1.0 + 1.0 / 2.0)  # trapezoid


def test_short_repr_in_data_sheet_units():
    assert repr(IIWA14).startswith("JointLimits(speed=[85, 85, 100, 75, 130, 135, 135] deg/s")


def test_urdf_speeds_apply_only_where_tighter():
    limits = arm_limits(np.full(7, 10.0))  # the pybullet model's placeholder
    np.testing.assert_array_equal(limits.velocity, IIWA14.velocity)
    tight = arm_limits(np.r_[0.5, np.full(6, 10.0)])
    assert tight.velocity[0] == 0.5 and (tight.velocity[1:] == IIWA14.velocity[1:]).all()
    with pytest.raises(ValueError, match="limits > 0"):
        JointLimits([1.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        JointFollower(np.zeros(3), IIWA14, DT)
