"""The live loop on recorded samples (no LSL): it equals the online filter, sample by sample."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import estimator_names
from phasefilter.live import ArraySource, CollectSink, McapSink, RecorderSink, Service
from phasefilter.live.messages import PER_TASK
from phasefilter.model.onset import DEFAULT_CONFIRM
from tests.live.conftest import REST_S, stream_at_rest


@pytest.mark.parametrize("method", estimator_names())
def test_outputs_equal_filter_session_on_the_samples_after_the_onset(live_library, method):
    name = live_library.names[1]
    t, y = stream_at_rest(name, seed=3)
    sink = CollectSink()
    stats = Service(live_library, ArraySource(t, y), [sink], method=method).run()
    outs = sink.outputs
    assert stats.n_samples == len(outs) == t.size  # one output per sample, none dropped
    assert [o.stamp for o in outs] == list(t)
    started = [o for o in outs if o.started]
    rest = [o for o in outs if not o.started]
    # the onset (the first displaced sample of the confirmed run) lies after the rest period,
    # not long after it (trimmed-library rule)
    onset = started[0].stamp - started[0].t
    assert REST_S <= onset < REST_S + 1.0
    assert all(o.status == "rest" and np.isnan(o.t) for o in rest)
    assert all(o.status == "filtered" for o in started)
    # the run's first samples were answered at rest while it was confirmed, and then fed
    after = t >= onset - 1e-12
    assert int(after.sum()) == len(started) + DEFAULT_CONFIRM
    ts = np.array([o.t for o in started])
    np.testing.assert_allclose(ts, (t[after] - onset)[DEFAULT_CONFIRM:], atol=1e-12)
    ref = pf.filter_session(live_library, pf.Session(t[after] - onset, y[after]), method)
    got = np.array([o.table for o in started])  # (n, tasks, PER_TASK)
    fed = slice(DEFAULT_CONFIRM, None)  # the reference's rows of the answered samples
    np.testing.assert_allclose(got[:, :, 0], np.exp(ref.log_probabilities[fed]), atol=1e-9)
    np.testing.assert_allclose(got[:, :, 1], ref.phase_mean[fed], atol=1e-9)
    np.testing.assert_allclose(got[:, :, 3], ref.alpha_mean[fed], atol=1e-9)
    np.testing.assert_allclose(got[:, :, 2], ref.phase_std[fed], atol=1e-9)
    assert started[-1].belief.task == name
    assert PER_TASK[:2] == ("probability", "phase")


def test_robot_command_is_the_prediction_over_the_horizon(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=4)
    sink = CollectSink()
    horizon = [0.01, 0.05, 0.3]
    Service(live_library, ArraySource(t, y), [sink], horizon=horizon).run()
    started = [o for o in sink.outputs if o.started]
    online = pf.OnlineFilter(live_library)
    onset = started[0].stamp - started[0].t
    for tj, yj in zip(t, y, strict=True):  # the run's samples before the onset was confirmed
        if onset - 1e-12 <= tj < started[0].stamp:
            online.update(tj - onset, yj)
    for o in started[:20]:
        online.update(o.t, o.y)
        np.testing.assert_allclose(
            o.robot, online.predict_robot_mean(o.t + np.array(horizon)), atol=1e-12
        )
    prior = pf.OnlineFilter(live_library).predict_robot_mean(np.array(horizon))
    np.testing.assert_allclose(sink.outputs[0].robot, prior)  # at rest: the prior's start


def test_untrimmed_library_warns_that_the_onset_comes_late(library):
    t, y = stream_at_rest(library.names[0], seed=5)
    with pytest.warns(UserWarning, match="untrimmed"):
        Service(library, ArraySource(t, y), [])


def test_onset_first_starts_the_clock_at_the_first_sample(library):
    t, y = stream_at_rest(library.names[0], seed=5, rest=0.0)
    sink = CollectSink()
    Service(library, ArraySource(t + 7.0, y), [sink], onset="first").run()
    assert sink.outputs[0].t == 0.0
    np.testing.assert_allclose([o.t for o in sink.outputs], t - t[0], atol=1e-12)


def test_markers_and_reset_start_new_trials(live_library):
    t1, y1 = stream_at_rest(live_library.names[0], seed=6)
    t2, y2 = stream_at_rest(live_library.names[2], seed=7)
    gap = t1[-1] + 0.5
    t, y = np.concatenate([t1, t2 + gap]), np.concatenate([y1, y2])
    sink = CollectSink()
    service = Service(live_library, ArraySource(t, y, markers=[(gap - 0.1, "reset")]), [sink])
    stats = service.run()
    assert stats.n_trials == 2 and stats.n_markers == 1
    trial = np.array([o.trial for o in sink.outputs])
    assert (trial[: t1.size] == 1).all() and (trial[t1.size :] == 2).all()
    second = [o for o in sink.outputs if o.trial == 2]
    assert second[0].status == "rest" and second[0].belief.n_samples == 0  # a fresh filter
    assert second[-1].belief.task == live_library.names[2]
    # a marker text outside reset_markers starts nothing: the second movement then falls
    # into the first trial, where it fits no task
    sink = CollectSink()
    service = Service(
        live_library,
        ArraySource(t, y, markers=[(gap - 0.1, "note")]),
        [sink],
        reset_markers=["reset"],
    )
    with pytest.warns(UserWarning, match="outliers for every task"):
        stats = service.run()
    assert stats.n_trials == 1 and stats.n_markers == 1


def test_a_refused_sample_is_passed_on_as_rejected_not_dropped(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=8)
    y = y.copy()
    y[-5] = 1e20  # the filter refuses a magnitude no sensor gives
    sink = CollectSink()
    stats = Service(live_library, ArraySource(t, y), [sink]).run()
    assert stats.n_samples == t.size and stats.n_rejected == 1
    bad = sink.outputs[-5]
    assert bad.status == "rejected" and "at most 1e+15" in bad.reason
    assert bad.belief is sink.outputs[-6].belief  # unchanged by the refused sample
    assert sink.outputs[-1].status == "filtered"


def test_stop_from_another_thread_ends_the_loop_and_closes_sinks(live_library, tmp_path):
    t, y = stream_at_rest(live_library.names[0], seed=9)
    recorder = RecorderSink(tmp_path / "rec")
    service = Service(live_library, ArraySource(t, y, realtime=True), [recorder])
    threading.Timer(0.8, service.stop).start()
    stats = service.run()
    assert 0 < stats.n_samples < t.size  # stopped early, in under the stream's length
    session = pf.Session.load(recorder.paths[0])
    assert session.n_samples == stats.n_samples
    np.testing.assert_allclose(session.y, y[: stats.n_samples], atol=1e-12, equal_nan=True)
    summary = json.loads(recorder.paths[0].with_suffix(".json").read_text())
    assert summary["n_samples"] == stats.n_samples


def test_recording_holds_every_trial_and_its_onset(live_library, tmp_path):
    t1, y1 = stream_at_rest(live_library.names[0], seed=10)
    t2, y2 = stream_at_rest(live_library.names[1], seed=11)
    gap = t1[-1] + 0.5
    t, y = np.concatenate([t1, t2 + gap]), np.concatenate([y1, y2])
    sink, recorder = CollectSink(), RecorderSink(tmp_path / "rec")
    Service(live_library, ArraySource(t, y, markers=[(gap - 0.1, "reset")]), [sink, recorder]).run()
    assert [p.name for p in recorder.paths] == ["trial-001.csv", "trial-002.csv"]
    for k, (tk, yk) in enumerate(((t1, y1), (t2, y2))):
        session = pf.Session.load(recorder.paths[k])
        np.testing.assert_allclose(session.t, tk - tk[0], atol=1e-9)
        np.testing.assert_allclose(session.y, yk, atol=1e-12)
        summary = json.loads(recorder.paths[k].with_suffix(".json").read_text())
        first = next(o for o in sink.outputs if o.trial == k + 1 and o.started)
        onset = first.stamp - first.t  # the run's first sample, in the stream's clock
        assert summary["onset_t"] == pytest.approx(onset - (tk[0] + (gap if k else 0)))
    # a folder with a recording is never written over
    with pytest.raises(FileExistsError, match="already holds a recording"):
        RecorderSink(tmp_path / "rec")


def test_mcap_sink_writes_every_belief(live_library, tmp_path):
    from phasefilter.io.formats import read_beliefs_mcap

    t, y = stream_at_rest(live_library.names[2], seed=12)
    sink = CollectSink()
    path = tmp_path / "beliefs.mcap"
    Service(live_library, ArraySource(t, y), [sink, McapSink(path)]).run()
    messages = read_beliefs_mcap(path)
    beliefs, robot = messages["/phasefilter/belief"], messages["/phasefilter/robot"]
    assert len(beliefs) == len(robot) == t.size
    for body, out in zip(beliefs, sink.outputs, strict=True):
        assert body["status"] == out.status and body["trial"] == out.trial
        assert (body["t"] is None) == (not out.started)  # JSON has no NaN
        p = body["tasks"][out.belief.names[0]]["probability"]
        assert p == pytest.approx(out.table[0, 0], abs=1e-12)
    with pytest.raises(FileExistsError):
        McapSink(path)


def test_bad_arguments_are_named(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=1)
    source = ArraySource(t, y)
    with pytest.raises(TypeError, match="library"):
        Service("lib.npz", source)
    with pytest.raises(TypeError, match="source"):
        Service(live_library, [t, y])
    with pytest.raises(TypeError, match="sinks"):
        Service(live_library, source, [print])
    with pytest.raises(ValueError, match="onset"):
        Service(live_library, source, onset="later")
    with pytest.raises(ValueError, match="horizon"):
        Service(live_library, source, horizon=[0.1, 0.05])
    with pytest.raises(ValueError, match="3 human DoFs"):
        Service(live_library, ArraySource(t, y[:, :2])).run()


def test_a_spike_in_the_rest_does_not_start_the_trial(live_library):
    """One sample of 100x the motion's range while the person rests: rejected by neither
    the onset rule nor the filter, it is not taken for the movement; the trial starts where
    the clean stream's does and every answer after it is the clean stream's."""
    t, y = stream_at_rest(live_library.names[0], seed=21)
    spiked = y.copy()
    k = int(np.searchsorted(t, 0.4))
    spiked[k] += 100.0 * np.ptp(y, axis=0)
    outs = {}
    for label, values in (("clean", y), ("spiked", spiked)):
        sink = CollectSink()
        Service(live_library, ArraySource(t, values), [sink]).run()
        outs[label] = sink.outputs
    first = {label: next(o for o in out if o.started) for label, out in outs.items()}
    assert first["spiked"].stamp == first["clean"].stamp > t[k]
    assert first["spiked"].t == first["clean"].t
    for a, b in zip(outs["clean"], outs["spiked"], strict=True):
        if a.started:
            np.testing.assert_allclose(b.table, a.table, atol=1e-12)


class _SlowSink(CollectSink):
    """A sink that takes 5 ms a write."""

    def write(self, out):
        import time

        time.sleep(0.005)
        super().write(out)


def test_the_stats_say_where_a_samples_time_goes(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=4)
    stats = Service(live_library, ArraySource(t, y), [_SlowSink()]).run()
    assert set(stats.stages) == {"waiting", "filter", "answer", "sinks"}
    for median, p99 in stats.stages.values():
        assert 0.0 <= median <= p99 < 1.0
    assert stats.stages["sinks"][0] >= 0.005  # the slow sink's sleep, seen where it is
    assert stats.stages["filter"][0] < 0.005
    assert "per sample, median / p99 ms: waiting" in str(stats)
