import numpy as np
import pytest

from phasefilter import Demonstration


def test_rebases_time_and_freezes_arrays():
    demo = Demonstration(np.array([2.0, 2.5, 3.0]), np.zeros((3, 3)), np.ones((3, 7)))
    np.testing.assert_array_equal(demo.t, [0.0, 0.5, 1.0])
    assert (demo.n_steps, demo.n_human, demo.n_robot, demo.duration) == (3, 3, 7, 1.0)
    with pytest.raises(ValueError):
        demo.human[0, 0] = 1.0


def test_robot_may_be_absent():
    demo = Demonstration(np.arange(4.0), np.zeros((4, 2)))
    assert demo.n_robot == 0 and demo.dofs.shape == (4, 2)


@pytest.mark.parametrize(
    ("t", "human", "robot", "match"),
    [
        ([0, 1, 1], np.zeros((3, 3)), None, "strictly increasing"),
        ([0, 2, 1], np.zeros((3, 3)), None, "strictly increasing"),
        ([0.0], np.zeros((1, 3)), None, "at least 2 samples"),
        ([0, 1, 2], np.zeros((2, 3)), None, r"human with shape \(3, n_human\)"),
        ([0, 1, 2], np.zeros((3, 3)), np.zeros((4, 7)), r"robot with shape \(3, n_robot\)"),
        ([0, 1, 2], np.array([[0, 0, np.nan]] * 3), None, "human with finite values"),
        ([0, np.inf, 2], np.zeros((3, 3)), None, "t with finite values"),
        ([0, 1, 2], np.zeros(3), None, "human with 2 dimension"),
    ],
)
def test_invalid_demonstrations(t, human, robot, match):
    with pytest.raises(ValueError, match=match):
        Demonstration(np.asarray(t, dtype=float), human, robot)


def test_non_numeric_is_type_error():
    with pytest.raises(TypeError, match="human as an array of numbers"):
        Demonstration(np.arange(3.0), "abc")
