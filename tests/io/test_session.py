"""Sessions: files round trip (npz and CSV), old versions load, bad files are refused clearly."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core import archive


@pytest.fixture
def session():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 2, 30))
    y = rng.normal(size=(30, 3))
    y[rng.random(y.shape) < 0.2] = np.nan
    robot = rng.normal(size=(30, 7))
    return pf.Session(t, y, {"subject": "s01", "rate_hz": 50}, robot)


def test_npz_round_trip_keeps_robot_and_metadata(session, tmp_path):
    loaded = pf.Session.load(session.save(tmp_path / "s"))
    np.testing.assert_array_equal(loaded.t, session.t)
    np.testing.assert_array_equal(loaded.y, session.y)  # NaN in the same places
    np.testing.assert_array_equal(loaded.robot, session.robot)
    assert loaded.metadata == session.metadata


def test_csv_round_trip_is_exact(session, tmp_path):
    path = session.to_csv(tmp_path / "s.csv")
    header = path.read_text().splitlines()[1]
    assert header.startswith("t,human_0,human_1,human_2,robot_0")
    loaded = pf.Session.from_csv(path)
    np.testing.assert_array_equal(loaded.t, session.t)
    np.testing.assert_array_equal(loaded.y, session.y)
    np.testing.assert_array_equal(loaded.robot, session.robot)
    assert loaded.metadata == session.metadata


def test_csv_columns_in_any_order(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("human_1,t,human_0\n2.0,0.0,1.0\n,0.1,3.0\n")
    s = pf.Session.from_csv(path)
    np.testing.assert_array_equal(s.t, [0.0, 0.1])
    np.testing.assert_array_equal(s.y, [[1.0, 2.0], [3.0, np.nan]])
    assert s.robot is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,human_0,human_2\n0,1,2\n", "missing column human_1"),
        ("time,human_0\n0,1\n", "unknown column 'time'"),
        ("human_0\n1\n", "exactly one column 't'"),
        ("t,robot_0\n0,1\n", "missing columns human_0"),
        ("t,human_0\n0,1\n0.1\n", ":3: expected 2 fields"),
        ("t,human_0\n0,abc\n", "column 'human_0': expected a number, got 'abc'"),
        ("t,human_0\n,1\n", "column 't' must not be empty"),
        ("t,human_0,human_0\n0,1,1\n", "appears twice"),
    ],
)
def test_bad_csv_gives_a_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        pf.Session.from_csv(path)


def test_version_1_loads_and_unknown_versions_and_truncation_are_refused(session, tmp_path):
    v1 = archive.save_archive(tmp_path / "v1", "Session", 1, {"t": session.t, "y": session.y})
    assert pf.Session.load(v1).robot is None
    v9 = archive.save_archive(tmp_path / "v9", "Session", 9, {"t": session.t, "y": session.y})
    with pytest.raises(ValueError, match="Unsupported Session file version 9"):
        pf.Session.load(v9)
    good = session.save(tmp_path / "good")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated"):
        pf.Session.load(cut)
    with pytest.raises(FileNotFoundError):
        pf.Session.from_csv(tmp_path / "missing.csv")


def test_a_failed_write_leaves_the_old_file(session, tmp_path):
    path = session.to_csv(tmp_path / "s.csv")
    before = path.read_bytes()

    def boom(handle):
        handle.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        archive.atomic_write(path, boom)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.csv"]


def test_bad_session_arguments():
    with pytest.raises(ValueError, match="robot with shape"):
        pf.Session(np.arange(3.0), np.zeros((3, 2)), robot=np.zeros((2, 7)))
    with pytest.raises(TypeError, match="JSON-serialisable"):
        pf.Session(np.arange(3.0), np.zeros((3, 2)), {"f": object()})
