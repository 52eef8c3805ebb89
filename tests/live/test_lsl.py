"""LSL loopback: a stream played at its real rate is served; what comes out equals the filter.

Each test makes streams with names of its own and stops by itself (bounded waits).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.live import LslPlayer, LslSink, LslSource, RecorderSink, Service
from phasefilter.live.messages import HEAD, PER_TASK, belief_channels
from phasefilter.model.onset import DEFAULT_CONFIRM
from tests.live.conftest import stream_at_rest

pylsl = pytest.importorskip("pylsl")


class Receiver:
    """Collects every sample of an LSL stream in a background thread."""

    def __init__(self, name: str) -> None:
        found = pylsl.resolve_byprop("name", name, 1, 10.0)
        assert found, f"no stream {name}"
        self.info = found[0]
        self.inlet = pylsl.StreamInlet(self.info)
        self.inlet.open_stream(10.0)
        self.rows: list[list[float]] = []
        self.stamps: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            rows, stamps = self.inlet.pull_chunk(timeout=0.05, min_samples=1)
            self.rows += rows
            self.stamps += stamps

    def wait_for(self, n: int, timeout: float) -> None:
        end = time.monotonic() + timeout
        while len(self.rows) < n and time.monotonic() < end:
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.inlet.close_stream()


def serve_in_thread(service: Service, **kwargs) -> tuple[threading.Thread, dict]:
    result: dict = {}

    def run() -> None:
        try:
            result["stats"] = service.run(**kwargs)
        except BaseException as exc:  # surfaced by the test
            result["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result


def finish(service: Service, thread: threading.Thread, result: dict, n: int) -> None:
    """Wait (10 s at most) until ``n`` samples are served, stop, and surface any error."""
    end = time.monotonic() + 10.0
    while service.stats().n_samples < n and time.monotonic() < end:
        time.sleep(0.05)
    service.stop()
    thread.join(10.0)
    assert "error" not in result, result.get("error")


@pytest.mark.slow  # real time: a trial played at its rate
def test_served_beliefs_equal_filter_session_on_the_same_samples(live_library, unique_name):
    t, y = stream_at_rest(live_library.names[0], seed=21)
    player = LslPlayer(t, y, unique_name, source_id=unique_name)
    service = Service(live_library, LslSource(unique_name), [LslSink(unique_name)])
    thread, result = serve_in_thread(service, duration=30.0, connect_timeout=10.0)
    assert player.wait_for_consumers(10.0)
    belief = Receiver(f"{unique_name}-belief")
    robot = Receiver(f"{unique_name}-robot")
    player.play()  # real rate: ~4 s
    belief.wait_for(t.size, 10.0)
    robot.wait_for(t.size, 10.0)
    service.stop()
    thread.join(10.0)
    belief.close()
    robot.close()
    assert "error" not in result, result.get("error")
    assert result["stats"].n_samples == t.size  # none lost
    assert len(belief.rows) == len(robot.rows) == t.size
    # channel labels as documented
    labels = belief.inlet.info(5.0).desc().child("channels").child("channel")
    assert labels.child_value("label") == HEAD[0]
    rows = np.array(belief.rows)
    assert rows.shape[1] == len(belief_channels(live_library.names))
    # every output is stamped with its input's stamp (moved onto this machine's clock)
    offset = np.array(belief.stamps) - np.array(player.stamps)
    assert np.ptp(offset) < 1e-9 and abs(offset[0]) < 0.01
    started = rows[:, HEAD.index("started")] == 1
    ts = rows[started, 0]
    pushed = np.array(player.stamps)
    # the onset is the run's first sample, DEFAULT_CONFIRM samples before the first answer
    # after it (those were answered at rest while it was confirmed, then fed to the filter)
    first = int(np.flatnonzero(started)[0])
    onset = first - DEFAULT_CONFIRM
    np.testing.assert_allclose(ts, pushed[started] - pushed[onset], atol=1e-9)
    fed = pushed[onset:] - pushed[onset]
    ref = pf.filter_session(live_library, pf.Session(fed, y[onset:]))
    table = rows[started, len(HEAD) :].reshape(ts.size, len(live_library.names), len(PER_TASK))
    answered = slice(DEFAULT_CONFIRM, None)
    np.testing.assert_allclose(table[:, :, 0], np.exp(ref.log_probabilities[answered]), atol=1e-9)
    np.testing.assert_allclose(table[:, :, 1], ref.phase_mean[answered], atol=1e-9)
    np.testing.assert_allclose(table[:, :, 2], ref.phase_std[answered], atol=1e-9)
    np.testing.assert_allclose(table[:, :, 3], ref.alpha_mean[answered], atol=1e-9)
    # the robot outlet: the next command first, n_steps x n_robot per sample
    n_robot = live_library[live_library.names[0]].n_robot
    assert np.array(robot.rows).shape == (t.size, 10 * n_robot)


# the replay resumes where it stopped, seconds later: the movement fits no task after the gap
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:.*outliers for every task")
def test_a_stream_that_stops_is_waited_for_and_reconnected(live_library, unique_name, tmp_path):
    t, y = stream_at_rest(live_library.names[1], seed=22)
    half = t.size // 2
    first = LslPlayer(t[:half], y[:half], unique_name)  # no source_id: LSL cannot recover it
    recorder = RecorderSink(tmp_path / "rec")
    source = LslSource(unique_name, reconnect_after=0.5)
    service = Service(live_library, source, [recorder])
    thread, result = serve_in_thread(service, duration=30.0)
    assert first.wait_for_consumers(10.0)
    first.play()
    time.sleep(0.3)
    first.stop()  # the stream disappears
    time.sleep(1.5)
    second = LslPlayer(t[half:] - t[half], y[half:], unique_name)
    assert second.wait_for_consumers(10.0)  # the service found it again
    second.play()
    finish(service, thread, result, t.size)
    stats = result["stats"]
    assert stats.n_reconnects >= 1
    assert stats.n_samples == t.size and stats.n_trials == 1  # the gap is bridged, not a trial
    session = pf.Session.load(recorder.paths[0])
    np.testing.assert_allclose(session.y, y, atol=1e-12)


def test_a_stream_with_the_wrong_channel_count_is_refused_in_one_line(live_library, unique_name):
    t, y = stream_at_rest(live_library.names[0], seed=23)
    player = LslPlayer(t, y[:, :2], unique_name)
    with pytest.raises(ValueError, match=r"has 2 channels; the library expects 3 human DoFs"):
        Service(live_library, LslSource(unique_name), []).run(connect_timeout=10.0)
    player.stop()


def test_a_stream_declaring_other_units_is_refused(live_library, unique_name):
    t, y = stream_at_rest(live_library.names[0], seed=24)
    player = LslPlayer(t, 1000 * y, unique_name, unit="mm")
    with pytest.raises(ValueError, match=r"declares its channels in 'mm'"):
        Service(live_library, LslSource(unique_name), [], units="m").run(connect_timeout=10.0)
    player.stop()


def test_no_stream_is_a_timeout_naming_it(live_library, unique_name):
    with pytest.raises(TimeoutError, match=unique_name):
        Service(live_library, LslSource(unique_name), []).run(connect_timeout=0.5)


@pytest.mark.slow  # real time: a trial played at its rate
def test_a_marker_stream_starts_trials(live_library, unique_name):
    t1, y1 = stream_at_rest(live_library.names[0], seed=25)
    t2, y2 = stream_at_rest(live_library.names[2], seed=26)
    gap = t1[-1] + 0.3
    t, y = np.concatenate([t1, t2 + gap]), np.concatenate([y1, y2])
    player = LslPlayer(t, y, unique_name, markers=f"{unique_name}-m", trial_starts=[0.0, gap])
    source = LslSource(unique_name, markers=f"{unique_name}-m")
    from phasefilter.live import CollectSink

    sink = CollectSink()
    service = Service(live_library, source, [sink])
    thread, result = serve_in_thread(service, duration=30.0)
    assert player.wait_for_consumers(10.0)
    time.sleep(0.3)
    player.play()
    finish(service, thread, result, t.size)
    trials = np.array([o.trial for o in sink.outputs])
    assert result["stats"].n_trials == 2
    # a marker applies when it is read: samples read with it, before it, may stay in the old
    # trial (marker and samples travel on separate connections); here at most two
    first_of_second = int(np.argmax(trials == 2))
    assert t1.size <= first_of_second <= t1.size + 2
    assert (trials[:first_of_second] == 1).all() and (trials[first_of_second:] == 2).all()
    assert [o for o in sink.outputs if o.trial == 2][-1].belief.task == live_library.names[2]
