"""The live edge: bad stamps, bad values, clocks that jump or freeze, bounded statistics.

Every case feeds a recorded stream with one kind of damage through the service, with a
recorder and a collecting sink: the service never stops, every sample gets its output, the
recording keeps what arrived (never a changed time), and a warning says so once.
"""

from __future__ import annotations

import csv
import logging
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.live import CollectSink, RecorderSink, Service
from phasefilter.live.messages import Sample
from phasefilter.live.service import LagHistogram
from tests.live.conftest import stream_at_rest


class ListSource:
    """Samples exactly as given (any stamp, any value), as fast as read."""

    name = "list"
    units = None

    def __init__(self, stamps, values):
        self.samples = [
            Sample(float(s), np.asarray(v, float)) for s, v in zip(stamps, values, strict=True)
        ]
        self.n_channels = len(values[0])
        self._next = 0

    @property
    def finished(self):
        return self._next >= len(self.samples)

    def clock(self):
        return time.monotonic()

    def connect(self, timeout):
        pass

    def read(self, timeout):
        if self.finished:
            return []
        self._next += 1
        return [self.samples[self._next - 1]]

    def close(self):
        pass


def _serve(library, stamps, values, tmp_path, **kwargs):
    sink = CollectSink()
    recorder = RecorderSink(tmp_path / "rec")
    stats = Service(library, ListSource(stamps, values), [sink, recorder], **kwargs).run()
    assert stats.n_samples == len(sink.outputs) == len(stamps)  # one output per sample
    return stats, sink.outputs, recorder


def _rejected_rows(recorder):
    rows = []
    for path in recorder.paths:
        if path.name.endswith("-rejected.csv"):
            with open(path) as handle:
                rows += list(csv.DictReader(handle))
    return rows


def test_an_infinite_value_and_a_nan_stamp_are_rejected_and_the_recording_goes_on(
    live_library, tmp_path, caplog
):
    t, y = stream_at_rest(live_library.names[0], seed=11)
    y = y.copy()
    y[40, 1] = np.inf
    y[41, 0] = -np.inf
    stamps = 100.0 + t
    stamps[60] = np.nan
    with caplog.at_level(logging.WARNING, logger="phasefilter.live"):
        stats, outs, recorder = _serve(live_library, stamps, y, tmp_path)
    assert [outs[k].status for k in (40, 41, 60)] == ["rejected"] * 3
    assert "infinite" in outs[40].reason and "not a finite number" in outs[60].reason
    assert stats.n_rejected == 3 and stats.n_trials == 1
    assert outs[-1].status == "filtered" and outs[-1].belief.task == live_library.names[0]
    # logged once per kind: two kinds, two lines
    lines = [r.message for r in caplog.records if "rejected" in r.message]
    assert len(lines) == 2
    # the recording: the session file loads with every other sample at its own time, the
    # three rejected ones are in the rejected file as they arrived
    session = pf.Session.load(recorder.paths[0])
    assert session.n_samples == t.size - 3
    keep = np.setdiff1d(np.arange(t.size), [40, 41, 60])
    np.testing.assert_allclose(session.t, stamps[keep] - stamps[0], atol=1e-9)
    rows = _rejected_rows(recorder)
    assert [r["stamp"] for r in rows] == [repr(float(stamps[40])), repr(float(stamps[41])), "nan"]
    assert float(rows[0]["human_1"]) == np.inf


def test_a_clock_reset_back_starts_a_new_trial_that_is_filtered(live_library, tmp_path, caplog):
    t, y = stream_at_rest(live_library.names[1], seed=12)
    stamps = np.concatenate([2000.0 + t, 1000.0 + t])  # the stream came back 1000 s earlier
    values = np.concatenate([y, y])
    with caplog.at_level(logging.WARNING, logger="phasefilter.live"):
        stats, outs, recorder = _serve(live_library, stamps, values, tmp_path)
    assert stats.n_trials == 2 and stats.n_clock_jumps == 1 and stats.n_rejected == 0
    second = outs[t.size :]
    assert {o.trial for o in second} == {2}
    assert second[-1].status == "filtered" and second[-1].belief.task == live_library.names[1]
    assert any("jumped back by 10" in r.message for r in caplog.records)
    # both trials recorded at their own stamps: no time rewritten
    first, again = (pf.Session.load(p) for p in recorder.paths if p.suffix == ".csv")
    np.testing.assert_allclose(first.t, t - t[0], atol=1e-9)
    np.testing.assert_allclose(again.t, t - t[0], atol=1e-9)


def test_an_hour_gap_mid_trial_ends_the_trial(live_library, tmp_path):
    t, y = stream_at_rest(live_library.names[0], seed=13)
    stamps = 50.0 + t
    stamps[t.size // 2 :] += 3600.0
    stats, outs, _ = _serve(live_library, stamps, y, tmp_path)
    assert stats.n_clock_jumps == 1 and stats.n_trials == 2
    after = outs[t.size // 2]
    assert after.trial == 2 and after.status == "rest"  # a new trial waits for its onset


def test_a_frozen_clock_is_detected_warned_once_and_keeps_buffers_bounded(
    live_library, tmp_path, caplog
):
    t, y = stream_at_rest(live_library.names[0], seed=14)
    stamps = np.full(t.size, 7.0)
    with caplog.at_level(logging.WARNING, logger="phasefilter.live"):
        stats, outs, recorder = _serve(live_library, stamps, y, tmp_path)
    assert stats.n_rejected == t.size - 1
    assert all("frozen clock" in o.reason for o in outs[1:])
    assert sum("frozen clock" in r.message for r in caplog.records) == 1
    assert len(_rejected_rows(recorder)) == t.size - 1
    assert {r["stamp"] for r in _rejected_rows(recorder)} == {"7.0"}  # kept as it arrived


def test_lag_statistics_are_a_bounded_histogram_close_to_the_exact_percentiles():
    rng = np.random.default_rng(0)
    lags = np.exp(rng.normal(np.log(2e-3), 0.8, 200_000))
    hist = LagHistogram()
    for lag in lags[:20_000]:
        hist.add(lag)
    size = hist.counts.nbytes
    for lag in lags[20_000:]:
        hist.add(lag)
    hist.add(float("nan"))
    assert hist.counts.nbytes == size and hist.n == lags.size
    for q in (50, 99):
        assert hist.percentile(q) == pytest.approx(np.percentile(lags, q), rel=0.01)
    assert hist.max == lags.max()
    assert np.isnan(LagHistogram().percentile(50))


@pytest.mark.slow  # processes that wait a few seconds
def test_a_signal_while_waiting_for_the_stream_stops_cleanly(live_library, unique_name, tmp_path):
    """SIGINT and SIGTERM (one process each, side by side) while no stream has appeared."""
    pytest.importorskip("pylsl")
    library = live_library.save(tmp_path / "lib.npz")
    command = [
        sys.executable,
        "-m",
        "phasefilter",
        "serve",
        "--library",
        str(library),
        "--input",
        f"lsl:{unique_name}",
        "--lsl-prefix",
        "",
        "--connect-timeout",
        "60",
    ]
    serves = {
        sig: subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    logs = {sig: [] for sig in serves}
    readers = [
        threading.Thread(target=lambda s=s, p=p: logs[s].extend(p.stderr), daemon=True)
        for s, p in serves.items()
    ]
    for reader in readers:
        reader.start()
    end = time.monotonic() + 60.0  # until each says it serves (its run has begun)
    while time.monotonic() < end and not all(
        any("serving" in line for line in lines) for lines in logs.values()
    ):
        time.sleep(0.05)
    time.sleep(0.5)  # warming up or waiting for a stream that never comes
    for sig, serve in serves.items():
        serve.send_signal(sig)
    for sig, serve in serves.items():
        out = serve.stdout.read()
        serve.wait(timeout=20)
        readers[list(serves).index(sig)].join(5)
        err = "".join(logs[sig])
        assert serve.returncode == 0, (sig, err)
        assert "Traceback" not in err
        assert "0 samples" in out


def test_several_streams_of_one_name_are_refused_with_the_candidates(unique_name):
    pylsl = pytest.importorskip("pylsl")
    from phasefilter.live.sources import resolve

    outlets = [
        pylsl.StreamOutlet(pylsl.StreamInfo(unique_name, "mocap", 3, 100, "float32", sid))
        for sid in ("left-rig", "right-rig")
    ]
    with pytest.raises(
        ValueError, match=r"2 LSL streams match.*left-rig.*right-rig|right-rig.*left-rig"
    ):
        resolve(unique_name, 5.0)
    info = resolve(f"{unique_name}@right-rig", 5.0)
    assert info.source_id() == "right-rig"
    del outlets


def test_a_foxglove_port_in_use_is_one_oserror_naming_it(live_library):
    pytest.importorskip("foxglove")
    import socket

    from phasefilter.live import FoxgloveSink
    from phasefilter.live.messages import Header

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        sink = FoxgloveSink(port)
        header = Header(
            names=live_library.names,
            n_human=3,
            n_robot=7,
            horizon=np.array([0.02]),
            method="mixture",
            source="test",
        )
        with pytest.raises(OSError, match=f"Foxglove server on 127.0.0.1:{port}"):
            sink.open(header)


def test_a_killed_mcap_recording_keeps_its_messages_up_to_the_last_flush(
    live_library, tmp_path, monkeypatch
):
    pytest.importorskip("mcap")
    from phasefilter.io.formats import read_beliefs_mcap
    from phasefilter.live import McapSink, sinks

    t, y = stream_at_rest(live_library.names[0], seed=15)
    collect = CollectSink()
    Service(live_library, ListSource(100.0 + t, y), [collect]).run()
    monkeypatch.setattr(sinks, "MCAP_FLUSH_S", 0.0)  # flush at every sample
    sink = McapSink(tmp_path / "live.mcap")
    service = Service(live_library, ListSource(100.0 + t[:50], y[:50]), [])
    sink.open(service.header)
    for out in collect.outputs[:50]:
        sink.write(out)
    killed = tmp_path / "killed.mcap"  # the file as a SIGKILL leaves it: no summary
    killed.write_bytes((tmp_path / "live.mcap").read_bytes())
    with pytest.warns(UserWarning, match="no summary"):
        got = read_beliefs_mcap(killed)
    assert len(got["/phasefilter/belief"]) == len(got["/phasefilter/robot"]) == 50
    # a torn last record: the messages before it
    killed.write_bytes(killed.read_bytes()[:-7])
    with pytest.warns(UserWarning):
        torn = read_beliefs_mcap(killed)
    assert 40 <= len(torn["/phasefilter/belief"]) <= 50
    sink.close()
    assert len(read_beliefs_mcap(tmp_path / "live.mcap")["/phasefilter/belief"]) == 50


class FastSource(ListSource):
    """A stream far faster than the service: samples 0.2 ms apart, released in real time."""

    def __init__(self, values, spacing=2e-4):
        super().__init__(np.arange(len(values)) * spacing, values)
        self.spacing = spacing

    def connect(self, timeout):
        # the stream starts 0.5 s after connect: the service's own start (sinks, the rest
        # belief) is not counted against it, however loaded the machine
        self._t0 = time.monotonic() + 0.5
        self.samples = [
            Sample(self._t0 + k * self.spacing, s.values) for k, s in enumerate(self.samples)
        ]

    def read(self, timeout):
        now = time.monotonic()
        out = []
        while not self.finished and self.samples[self._next].stamp <= now:
            out.append(self.samples[self._next])
            self._next += 1
        if not out and not self.finished:
            time.sleep(min(timeout, max(self.samples[self._next].stamp - now, 0.0)))
        return out


def test_max_lag_keeps_a_stream_faster_than_the_service_bounded(live_library):
    t, y = stream_at_rest(live_library.names[0], seed=16, rest=0.2)
    values = np.concatenate([y, y, y])
    free = CollectSink()
    Service(live_library, FastSource(values), [free], onset="first").run()
    assert max(o.lag for o in free.outputs) > 0.2  # unbounded: it grows with the backlog
    bounded = CollectSink()
    stats = Service(live_library, FastSource(values), [bounded], onset="first", max_lag=0.05).run()
    assert stats.n_samples == len(bounded.outputs) == len(values)  # every sample answered
    assert stats.n_skipped > 0 and stats.n_filtered > 0
    # bounded, not growing: the lag stays near max_lag to the end (one pause of a loaded
    # machine, a garbage collection, may stand out on its own: the 99th percentile is asked)
    lags = np.array([o.lag for o in bounded.outputs])
    assert np.percentile(lags, 99) < 0.05 + 0.05 and lags[-50:].max() < 0.05 + 0.05
    skipped = [o for o in bounded.outputs if o.status == "skipped"]
    assert all("behind the stream" in o.reason for o in skipped)
