"""The crash-safe session recorder: append-only, flushed per sample, survives SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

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
    assert pf.Session.load(path).n_samples == 5


def test_bad_use(tmp_path, library):
    path = tmp_path / "x.csv"
    rec = pf.SessionRecorder(path, 3)
    with pytest.raises(ValueError, match=r"y with shape \(3,\)"):
        rec.append(0.0, [1.0, 2.0])
    rec.append(0.5, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="t finite and >= the previous"):
        rec.append(0.4, [1.0, 2.0, 3.0])
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.append(1.0, [1.0, 2.0, 3.0])
    with pytest.raises(FileExistsError):
        pf.SessionRecorder(path, 3)  # never overwrites a recording
    with pytest.raises(ValueError, match="recorder of 3 human DoFs"):
        pf.OnlineFilter(library, recorder=pf.SessionRecorder(tmp_path / "y.csv", 2))


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_mid_session_loses_at_most_the_last_sample(tmp_path):
    path = tmp_path / "killed.csv"
    child = textwrap.dedent(
        f"""
        import sys, time
        import phasefilter as pf
        rec = pf.SessionRecorder({str(path)!r}, 3)
        j = 0
        while True:
            t, y = 0.01 * j, [float(j), 2.0 * j, float("nan") if j % 7 == 0 else -1.0 * j]
            rec.append(t, y)
            print(j + 1, flush=True)
            j += 1
            time.sleep(0.002)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    acknowledged = 0
    while acknowledged < 150:
        line = proc.stdout.readline()
        assert line, "the recording process ended early"
        acknowledged = int(line)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    session = pf.Session.load(path)
    assert session.n_samples >= acknowledged  # everything appended before the kill is there
    want = np.array([_sample(j)[1] for j in range(session.n_samples)])
    np.testing.assert_array_equal(session.y, want)
