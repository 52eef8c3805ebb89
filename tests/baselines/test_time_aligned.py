import numpy as np
import pytest

import phasefilter as pf
from phasefilter.baselines.time_aligned import dtw_align


def test_dtw_aligns_a_time_scaled_copy_onto_the_reference():
    t_ref = np.linspace(0.0, 2.0, 101)
    shape = lambda z: np.stack([np.sin(np.pi * z), z**2, np.cos(2 * z)], axis=1)  # noqa: E731
    ref = pf.Demonstration(t_ref, shape(t_ref / 2.0), shape(t_ref / 2.0)[:, :1])
    t_fast = np.linspace(0.0, 1.3, 66)
    fast = pf.Demonstration(t_fast, shape(t_fast / 1.3), shape(t_fast / 1.3)[:, :1])
    aligned = dtw_align(ref, fast)
    np.testing.assert_array_equal(aligned.t, ref.t)
    assert np.abs(aligned.human - ref.human).max() < 0.05
    assert np.abs(aligned.robot - ref.robot).max() < 0.05


def test_conditions_on_last_sample_at_phase_one(toy_data):
    model = pf.TimeAlignedProMP.fit(toy_data["plate_handover"], obs_noise=0.005)
    demo = toy_data["plate_handover"][0]
    t, y = demo.t[::5].copy(), demo.human[::5].copy()
    y[-1, 1] = np.nan  # partly occluded last sample still counts
    post = model.condition(t, y)
    expected = model.promp.condition(t[-1:], y[-1:], model.promp.duration / t[-1])
    np.testing.assert_array_equal(post.mean, expected.mean)
    assert post.alpha == pytest.approx(model.promp.duration / t[-1])
    pred = model.predict(demo.t, post)
    assert np.abs(pred.human.mean[-1] - demo.human[-1])[[0, 2]].max() < 0.02
    nothing = model.condition(t, np.full_like(y, np.nan))
    np.testing.assert_array_equal(nothing.mean, model.promp.mean)
