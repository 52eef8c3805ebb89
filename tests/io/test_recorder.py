"""The crash-safe session recorder: append-only, flushed per sample, survives SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import phasefilter as pf


def _sample(j: int) -> tuple[float, list[float]]:
    return 0.01 * j, [float(j), 2.0 * j, float("nan") if j % 7 == 0 else -1.0 * j]


def test_recorded_file_loads_as_the_session(tmp_path):
    path = tmp_path / "live.csv"
    with pf.SessionRecorder(path, 3, {"subject": "s1"}, n_robot=2) as rec:
        for j in range(20):
            t, y = _sample(j)
            rec.append(t, y, robot=[j, -j])
    session = pf.Session.load(path)
    assert session.metadata == {"subject": "s1"}
    want = np.array([_sample(j)[1] for j in range(20)])
    np.testing.assert_array_equal(session.t, [0.01 * j for j in range(20)])
    np.testing.assert_array_equal(session.y, want)
    np.testing.assert_array_equal(session.robot[:, 0], np.arange(20))
    assert "closed" in repr(rec)


def test_online_filter_records_through_it(tmp_path, library, toy_data):
    demo = toy_data["plate_handover"][0]
    with pf.SessionRecorder(tmp_path / "run.csv", 3) as rec:
        online = pf.OnlineFilter(library, record=True, recorder=rec)
        for j in range(0, 40, 4):
            online.update(demo.t[j], demo.human[j])
        with pytest.raises(ValueError, match="time must not go backwards"):
            online.update(0.0, demo.human[0])  # refused by the filter, not recorded
    session = pf.Session.load(tmp_path / "run.csv")
    history = online.history()
    np.testing.assert_array_equal(session.t, history.t)
    np.testing.assert_allclose(session.y, history.y)


def test_a_cut_last_line_is_dropped(tmp_path):
    path = tmp_path / "cut.csv"
    with pf.SessionRecorder(path, 3) as rec:
        for j in range(5):
            rec.append(*_sample(j))
    with open(path, "a") as handle:
        handle.write("0.05,5.0,1")  # killed while writing the sixth sample
    with pytest.warns(UserWarning, match="cut off mid-write"):
        assert pf.Session.load(path).n_samples == 5
    with pytest.warns(UserWarning, match="cut off mid-write"):  # every reader drops it
        assert pf.Session.from_csv(path).n_samples == 5


def test_a_complete_last_row_without_a_line_end_is_kept(tmp_path):
    """Only a row with missing fields is torn: an editor may drop the final line end."""
    path = tmp_path / "whole.csv"
    with pf.SessionRecorder(path, 3) as rec:
        for j in range(20):
            rec.append(*_sample(j))
    path.write_bytes(path.read_bytes().rstrip(b"\n"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        session = pf.Session.load(path)
    assert session.n_samples == 20
    np.testing.assert_allclose(session.y[-1], _sample(19)[1])
    path.write_bytes(path.read_bytes() + b"\n0.5,1.0,x")  # a number cut to junk: torn
    with pytest.warns(UserWarning, match="cut off mid-write"):
        assert pf.Session.load(path).n_samples == 20


def test_bad_use(tmp_path, library):
    path = tmp_path / "x.csv"
    rec = pf.SessionRecorder(path, 3)
    with pytest.raises(ValueError, match=r"y with shape \(3,\)"):
        rec.append(0.0, [1.0, 2.0])
    rec.append(0.5, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="t finite and after the previous"):
        rec.append(0.4, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="t finite and after the previous"):
        rec.append(0.5, [1.0, 2.0, 3.0])  # a duplicate time
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.append(1.0, [1.0, 2.0, 3.0])
    with pytest.raises(FileExistsError):
        pf.SessionRecorder(path, 3)  # never overwrites a recording
    with pytest.raises(ValueError, match="recorder of 3 human DoFs"):
        pf.OnlineFilter(library, recorder=pf.SessionRecorder(tmp_path / "y.csv", 2))


def test_truncation_at_every_byte_of_the_last_record(tmp_path):
    """Cut the file at each byte of its last row: at most that one sample is lost.

    A cut that leaves the row without all its fields drops it, with a warning; one that
    leaves every field (an editor's stripped line end, or a cut inside the last number)
    keeps it: a complete row is never thrown away.
    """
    path = tmp_path / "full.csv"
    with pf.SessionRecorder(path, 3, {"subject": "s1"}) as rec:
        for j in range(12):
            rec.append(*_sample(j))
    data = path.read_bytes()
    last_start = data.rstrip(b"\n").rfind(b"\n") + 1
    want = np.array([_sample(j)[1] for j in range(12)])
    cut = tmp_path / "cut.csv"
    kept = dropped = 0
    for offset in range(last_start, len(data) + 1):
        cut.write_bytes(data[:offset])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            session = pf.Session.load(cut)
        row = data[last_start:offset].decode()
        # every field present (an empty last cell reads as a component not seen)
        complete = offset == len(data) or row.count(",") == 3 and not row.endswith("-")
        n = 12 if complete and row else 11
        assert session.n_samples == n, offset
        assert len(caught) == int(not complete and offset > last_start), offset
        np.testing.assert_array_equal(session.y[:11], want[:11])
        assert session.metadata == {"subject": "s1"}
        kept += n == 12
        dropped += n == 11 and offset > last_start
    assert kept >= 2 and dropped >= 5  # both cases were met
    assert len(data) - last_start > 10  # the row was long enough to cut mid-number


_RECORDING_CHILD = textwrap.dedent(
    """
    import sys
    import phasefilter as pf
    rec = pf.SessionRecorder(sys.argv[1], 3)
    j = 0
    while True:
        t, y = 0.01 * j, [float(j), 2.0 * j, float("nan") if j % 7 == 0 else -1.0 * j]
        rec.append(t, y)
        print(j + 1, flush=True)
        j += 1
    """
)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_at_random_points_loses_at_most_the_last_sample(tmp_path):
    """24 recording processes, each killed after a random number of samples and delay."""
    import time

    rng = np.random.default_rng(2026)
    n_kills, batch = 24, 4
    survived = []
    for first in range(0, n_kills, batch):
        runs = []
        for k in range(first, first + batch):
            path = tmp_path / f"killed{k}.csv"
            proc = subprocess.Popen(
                [sys.executable, "-c", _RECORDING_CHILD, str(path)],
                stdout=subprocess.PIPE,
                text=True,
            )
            runs.append((proc, path, int(rng.integers(1, 400)), float(rng.uniform(0, 0.003))))
        for proc, path, target, delay in runs:
            acknowledged = 0
            while acknowledged < target:
                line = proc.stdout.readline()
                assert line, "the recording process ended early"
                acknowledged = int(line)
            time.sleep(delay)  # kill somewhere inside a later append, or between two
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            proc.stdout.close()
            session = pf.Session.load(path)
            assert session.n_samples >= acknowledged  # every acknowledged sample is there
            want = np.array([_sample(j)[1] for j in range(session.n_samples)])
            np.testing.assert_array_equal(session.y, want)
            survived.append(session.n_samples - acknowledged)
    assert len(survived) == n_kills


def test_a_reset_starts_a_new_recording_segment(tmp_path, library, toy_data):
    demo = toy_data["plate_handover"][0]
    rec = pf.SessionRecorder(tmp_path / "run.csv", 3, {"who": "s1"})
    online = pf.OnlineFilter(library, recorder=rec)
    for _trial in range(3):
        for j in range(0, 30, 3):
            online.update(demo.t[j], demo.human[j])  # each trial's clock starts at 0 again
        online.reset()
    online.recorder.close()
    names = [p.name for p in online.recordings]
    assert names == ["run.csv", "run-2.csv", "run-3.csv", "run-4.csv"]
    for k, path in enumerate(online.recordings[:3], start=1):
        session = pf.Session.load(path)
        np.testing.assert_allclose(session.t, demo.t[0:30:3])
        assert session.metadata["who"] == "s1"
        assert session.metadata.get("segment", 1) == k
    assert pf.Session.load(online.recordings[3]).n_samples == 0  # the trial not yet begun
