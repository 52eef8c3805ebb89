"""Onset detection in streams that start at rest."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from phasefilter.model.onset import OnsetDetector, default_threshold, detect_onset, trim_to_onset
from phasefilter.sim.synthetic import delay_onset


@pytest.mark.parametrize("delay", [0.3, 0.8, 1.5])
def test_detected_onset_follows_the_rest_before_the_movement(toy_data, delay):
    demos = toy_data["plate_handover"]
    threshold = default_threshold(demos)
    for demo in demos[:5]:
        base = detect_onset(demo.t, demo.human, threshold)
        late = delay_onset(demo, delay)
        found = detect_onset(late.t, late.human, threshold)
        shift = late.duration - demo.duration  # the rest actually prepended (whole samples)
        assert found is not None and base is not None
        # the rest pose of the delayed stream is the true start pose: detection is no later
        assert shift <= found <= shift + base + 1e-9


def test_online_detector_equals_the_batch_rule(toy_data):
    demo = delay_onset(toy_data["screw_handover"][0], 0.6)
    threshold = default_threshold(toy_data["screw_handover"])
    detector = OnsetDetector(threshold)
    online = None
    for t, y in zip(demo.t, demo.human, strict=True):
        online = detector.update(t, y)
    assert online == detect_onset(demo.t, demo.human, threshold)


def test_trim_to_onset_starts_the_clock_at_the_onset(toy_data):
    demo = delay_onset(toy_data["plate_handover"][0], 1.0)
    threshold = default_threshold(toy_data["plate_handover"])
    onset = detect_onset(demo.t, demo.human, threshold)
    trimmed = trim_to_onset(demo, threshold)
    assert trimmed.t[0] == 0.0
    assert trimmed.duration == pytest.approx(demo.duration - onset)
    np.testing.assert_array_equal(trimmed.human[0], demo.human[demo.t >= onset][0])


def test_no_movement_means_no_onset():
    t = np.linspace(0, 2, 50)
    y = np.zeros((50, 3)) + 1e-4 * np.random.default_rng(0).normal(size=(50, 3))
    assert detect_onset(t, y, threshold=0.01) is None


def test_bad_threshold():
    with pytest.raises(ValueError, match="threshold"):
        OnsetDetector(0.0)


def test_a_stream_that_does_not_start_at_rest_warns(toy_data):
    demo = toy_data["plate_handover"][0]
    threshold = default_threshold(toy_data["plate_handover"])
    late = demo.t >= 0.4 * demo.duration  # cut into the middle of the movement
    with pytest.warns(UserWarning, match="does not start at rest"):
        detect_onset(demo.t[late], demo.human[late], threshold)
    rested = delay_onset(demo, 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a stream that starts at rest does not warn
        detect_onset(rested.t, rested.human, threshold)


def test_sensor_noise_at_rest_neither_starts_nor_warns_at_the_noise_robust_threshold():
    from phasefilter.model.onset import noise_robust_threshold

    sigma = 0.005
    threshold = noise_robust_threshold(0.001, np.full(3, sigma))
    assert threshold == pytest.approx(4 * sigma * np.sqrt(3))
    rng = np.random.default_rng(3)
    t = np.arange(500) * 0.01
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(20):
            y = 0.3 + rng.normal(0.0, sigma, (t.size, 3))
            assert detect_onset(t, y, threshold) is None


def test_a_frozen_clock_keeps_the_detector_bounded():
    from phasefilter.model.onset import MAX_REST_SAMPLES, OnsetDetector

    detector = OnsetDetector(0.05)
    for _ in range(MAX_REST_SAMPLES + 2000):
        assert detector.update(1.0, np.zeros(3)) is None
    assert len(detector._rest) == MAX_REST_SAMPLES


@pytest.mark.parametrize("width", [1, 2])
def test_a_glitch_in_the_rest_does_not_start_the_movement(toy_data, width):
    """A spike of 100x the motion's range for one or two samples in the rest is not the
    onset (the default asks two more displaced samples in a row); the real onset is found
    where the clean stream's is. Without confirmation the glitch is taken for it."""
    from phasefilter.model.onset import DEFAULT_CONFIRM

    demos = toy_data["plate_handover"]
    threshold = default_threshold(demos)
    late = delay_onset(demos[0], 0.8)
    clean = detect_onset(late.t, late.human, threshold)
    spiked = late.human.copy()
    k = int(np.searchsorted(late.t, 0.5))  # after the rest window, well before the movement
    span = np.ptp(late.human, axis=0)
    spiked[k : k + width] += 100.0 * span
    assert width <= DEFAULT_CONFIRM
    assert detect_onset(late.t, spiked, threshold) == clean > late.t[k + width]
    assert detect_onset(late.t, spiked, threshold, confirm=0) == late.t[k]
    # the onset is the first displaced sample of the run, the same time with or without it
    assert detect_onset(late.t, late.human, threshold, confirm=0) == clean


def test_the_detector_hands_back_the_run_it_confirmed(toy_data):
    demo = delay_onset(toy_data["screw_handover"][0], 0.6)
    threshold = default_threshold(toy_data["screw_handover"])
    detector = OnsetDetector(threshold, confirm=3)
    found, j = None, -1
    while found is None:
        j += 1
        found = detector.update(demo.t[j], demo.human[j])
    assert found == demo.t[j - 3]  # the decision comes 3 samples after the onset
    assert [p[0] for p in detector.pending] == list(demo.t[j - 3 : j + 1])
    np.testing.assert_array_equal(detector.pending[-1][1], demo.human[j])
    with pytest.raises(ValueError, match="confirm"):
        OnsetDetector(threshold, confirm=-1)
