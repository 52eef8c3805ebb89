"""An adversarial suite: a careless script and a new user against the package and its CLI.

One section per class of failure (data loss, the recorder under I/O errors, untrusted files,
silent wrong answers, streams, files people really have, the front door, formats at the
command line). Each case ends in a correct result or one clear line, never a destroyed input,
a raw traceback or a confident answer about the wrong thing.
"""

from __future__ import annotations

import errno
import json
import os
import warnings
import zipfile

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core import archive
from phasefilter.cli import main
from phasefilter.io.demonstrations import read_demonstrations, write_demonstrations


@pytest.fixture
def files(tmp_path, library, toy_data):
    """A library file, a session CSV and a demonstration CSV, with their bytes."""
    lib = library.save(tmp_path / "lib2.npz")
    trial = toy_data["plate_handover"][0]
    session = pf.Session(trial.t[::3], trial.human[::3]).to_csv(tmp_path / "trial7.csv")
    demos = write_demonstrations(tmp_path / "demos.csv", {"a": toy_data["plate_handover"][:3]})
    return {"dir": tmp_path, "lib": lib, "session": session, "demos": demos}


def _cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err.strip()


def _one_line_error(code, err):
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err, err
    return err


# ----------------------------------------------------------------- 1. data loss
@pytest.mark.parametrize(
    "argv",
    [
        ["filter", "{session}", "--library", "{lib}", "-o", "{dir}/trial7"],
        ["filter", "{session}", "--library", "{lib}", "-o", "{dir}/trial7.csv", "--force"],
        ["smooth", "{dir}/sess.npz", "--library", "{lib}", "-o", "{dir}/sess", "--force"],
        ["smooth", "{session}", "--library", "{lib}", "-o", "{dir}/lib2", "--force"],
        ["filter", "{session}", "--library", "{lib}", "-o", "{dir}/link", "--force"],
    ],
    ids=[
        "filter-onto-session",
        "filter-force",
        "smooth-onto-session",
        "smooth-onto-library",
        "filter-through-a-link",
    ],
)
def test_an_output_never_resolves_to_an_input(files, capsys, argv):
    pf.Session(np.arange(3) * 0.1, np.zeros((3, 3))).save(files["dir"] / "sess.npz")
    os.symlink(files["session"], files["dir"] / "link.csv")
    before = {p: p.read_bytes() for p in files["dir"].iterdir() if p.is_file()}
    err = _one_line_error(*_cli(capsys, *(a.format(**files) for a in argv)))
    assert "refusing to write" in err and "input" in err
    assert {p: p.read_bytes() for p in files["dir"].iterdir() if p.is_file()} == before


def test_a_suffix_is_never_swapped_and_outputs_need_force(files, capsys):
    run = files["session"].with_name("run.csv")
    run.write_bytes(files["session"].read_bytes())
    kept = run.read_bytes()
    args = ["filter", run, "--library", files["lib"], "-o", files["dir"] / "run.v2"]
    assert _cli(capsys, *args)[0] == 0
    assert run.read_bytes() == kept  # run.v2.csv was written, not run.csv
    assert (files["dir"] / "run.v2.csv").exists() and (files["dir"] / "run.v2.png").exists()
    err = _one_line_error(*_cli(capsys, *args))
    assert "exists; pass --force" in err
    assert _cli(capsys, *args, "--force")[0] == 0


def test_no_folder_is_created_and_no_directory_written(files, capsys):
    err = _one_line_error(*_cli(capsys, "simulate", "-o", files["dir"] / "nope" / "x.csv"))
    assert "does not exist" in err and not (files["dir"] / "nope").exists()
    err = _one_line_error(*_cli(capsys, "train", files["demos"], "-o", files["dir"]))
    assert "is a directory" in err
    with pytest.raises(FileNotFoundError, match="No such folder"):
        pf.Session(np.zeros(1), np.zeros((1, 3))).save(files["dir"] / "nope" / "s")


def test_a_demo_folder_with_other_files_needs_force(files, capsys):
    err = _one_line_error(*_cli(capsys, "demo", "--toy", "--out", files["dir"]))
    assert "pass --force" in err


# ------------------------------------------------- 2. the recorder and I/O errors
def test_a_failed_append_leaves_the_file_as_it_was_and_a_retry_adds_one_row(tmp_path, monkeypatch):
    path = tmp_path / "live.csv"
    rec = pf.SessionRecorder(path, 3)
    rec.append(0.0, [1.0, 2.0, 3.0])
    before = path.read_bytes()
    real_write = os.write
    calls = {"n": 0}

    def full_disk(fd, data):
        calls["n"] += 1
        if calls["n"] == 1:
            return real_write(fd, data[:4])  # part of the row reaches the file
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full_disk)
    with pytest.raises(OSError, match="No space"):
        rec.append(0.1, [4.0, 5.0, 6.0])
    monkeypatch.setattr(os, "write", real_write)
    assert path.read_bytes() == before  # the partial row is gone
    rec.append(0.1, [4.0, 5.0, 6.0])  # the caller's retry
    rec.close()
    session = pf.Session.load(path)
    np.testing.assert_array_equal(session.t, [0.0, 0.1])


def test_a_recorder_that_cannot_undo_a_failed_write_refuses_more(tmp_path, monkeypatch):
    rec = pf.SessionRecorder(tmp_path / "live.csv", 3)

    def broken(*args):
        raise OSError(errno.EIO, "I/O error")

    monkeypatch.setattr(os, "write", broken)
    monkeypatch.setattr(os, "ftruncate", broken)
    with pytest.raises(OSError):
        rec.append(0.0, [1.0, 2.0, 3.0])
    monkeypatch.undo()
    with pytest.raises(ValueError, match="unusable"):
        rec.append(0.0, [1.0, 2.0, 3.0])
    assert "broken" in repr(rec)
    rec.close()


@pytest.mark.parametrize("times", ["0.0,0.1,0.1", "0.0,0.2,0.1"], ids=["duplicate", "backwards"])
def test_session_files_with_times_that_do_not_increase_name_the_line(tmp_path, times):
    rows = "\n".join(f"{t},1,2,3" for t in times.split(","))
    path = tmp_path / "s.csv"
    path.write_text(f"t,human_0,human_1,human_2\n{rows}\n")
    with pytest.raises(ValueError, match=r"s.csv:4: t = 0.1 does not come after"):
        pf.Session.from_csv(path)


# --------------------------------------------------------- 3. untrusted files
def _zip_with_member(path, name, npy_bytes):
    with zipfile.ZipFile(path, "w") as bundle:
        bundle.writestr(name, npy_bytes)


def _npy_header(shape, descr="<f8"):
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    text = repr(header).encode("latin1")
    text += b" " * (63 - (len(text) + 10) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text


@pytest.mark.parametrize(
    "make",
    [
        lambda p: p.write_text("t,human_0\n0,1\n"),
        lambda p: (
            np.save(p.with_suffix(".npy"), np.array([{"a": 1}], dtype=object))
            or p.write_bytes(p.with_suffix(".npy").read_bytes())
        ),
        lambda p: _zip_with_member(p, "mean.npy", _npy_header((10**12,)) + b"\0" * 64),
        lambda p: _zip_with_member(p, "mean.npy", _npy_header((3,), "|O") + b"\0" * 24),
        lambda p: _zip_with_member(p, "__header__.npy", _npy_header((10,), "|u1") + b"[" * 10),
    ],
    ids=["csv", "pickle-npy", "huge-shape", "object-dtype", "truncated-header"],
)
def test_a_file_that_is_not_ours_is_one_clear_error(tmp_path, make):
    path = tmp_path / "lib.npz"
    make(path)
    with pytest.raises(ValueError, match="Cannot read") as info:
        pf.TaskLibrary.load(path)
    assert "pickle" not in str(info.value)


def test_a_crafted_header_cannot_recurse_or_allocate(tmp_path, library):
    arrays, meta = library["plate_handover"].to_arrays()
    nested = '{"x": ' * 5000 + "{}" + "}" * 5000
    text = '{"format": "phasefilter", "kind": "InteractionProMP", "version": 1, "model": '
    path = tmp_path / "deep.npz"
    payload = dict(arrays)
    payload["__header__"] = np.frombuffer((text + nested + "}").encode(), dtype=np.uint8)
    np.savez(path, **payload)
    with pytest.raises(ValueError, match="corrupt header"):
        pf.InteractionProMP.load(path)
    huge = dict(meta, n_basis=10**9)
    with pytest.raises(ValueError, match="n_basis"):
        pf.InteractionProMP.from_arrays(arrays, huge)
    path = archive.save_archive(tmp_path / "big", "InteractionProMP", 1, arrays, {"model": huge})
    with pytest.raises(ValueError, match="n_basis"):
        pf.InteractionProMP.load(path)


# ---------------------------------------------------- 4. silent wrong answers
@pytest.fixture
def partial(toy_data):
    trial = toy_data["screw_handover"][1]
    seen = slice(0, trial.n_steps // 2, 2)
    return trial.t[seen], trial.human[seen]


def test_wall_clock_times_are_refused_everywhere(library, partial):
    t, y = partial
    with pytest.raises(ValueError, match="wall-clock"):
        library.recognize(t + 1.7e9, y)
    with pytest.raises(ValueError, match="wall-clock"):
        pf.filter_session(library, pf.Session(t + 1.7e9, y))
    online = pf.OnlineFilter(library)
    with pytest.raises(ValueError, match="wall-clock"):
        online.update(1.7e9, y[0])
    assert online.belief.n_samples == 0


@pytest.mark.parametrize(
    ("shift", "scale", "match"),
    [(100.0, 1.0, "after every task's movement"), (0.0, 1000.0, "milliseconds")],
    ids=["clock-started-early", "milliseconds"],
)
def test_times_off_the_onset_warn(library, partial, shift, scale, match):
    t, y = partial
    with pytest.warns(UserWarning, match=match):
        library.recognize(t * scale + shift, y)
    with pytest.warns(UserWarning, match=match):
        pf.filter_session(library, pf.Session(t * scale + shift, y))


def test_times_from_the_onset_do_not_warn(library, partial):
    t, y = partial
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        library.recognize(t, y)
        library.recognize(t[:3], y[:3])  # three sparse samples are not milliseconds


def test_the_robot_units_do_not_change_the_human_recognition(toy_data, partial):
    t, y = partial
    recs = []
    for scale in (1.0, 1000.0):
        data = {
            n: [pf.Demonstration(d.t, d.human, d.robot * scale) for d in ds]
            for n, ds in toy_data.items()
        }
        recs.append(pf.TaskLibrary.fit(data, obs_noise=0.005).recognize(t, y))
    assert recs[0].task == recs[1].task == "screw_handover"
    for name in recs[0].names:
        assert recs[1].alpha[name].value == pytest.approx(recs[0].alpha[name].value, rel=1e-6)
        assert recs[1].probabilities[name] == pytest.approx(recs[0].probabilities[name], abs=1e-9)


def test_demonstration_columns_are_read_by_name(tmp_path):
    path = tmp_path / "d.csv"
    rows = ["task,demo,t,human_1,human_0,robot_0"]
    rows += [f"a,0,{0.1 * j:.1f},{10 + j},{j},{-j}" for j in range(6)]
    rows += [f"a,1,{0.1 * j:.1f},{20 + j},{j},{-j}" for j in range(5)]
    path.write_text("\n".join(rows) + "\n")
    demo = read_demonstrations(path)["a"][0]
    np.testing.assert_array_equal(demo.human[:, 0], np.arange(6))  # human_0
    np.testing.assert_array_equal(demo.human[:, 1], 10 + np.arange(6))  # human_1


@pytest.mark.parametrize("method", ["grid", "kalman"])
def test_a_value_of_1e154_is_an_error_not_nan(library, partial, method):
    t, y = partial
    bad = y.copy()
    bad[3, 1] = 1e154
    with pytest.raises(ValueError, match="at most 1e\\+15"):
        library.recognize(t, bad)
    online, twin = pf.OnlineFilter(library, method), pf.OnlineFilter(library, method)
    for j in range(6):
        twin.update(t[j], y[j])
        if j == 3:
            with pytest.raises(ValueError, match="at most"):
                online.update(t[j], bad[j])
            continue
        online.update(t[j], y[j])
    clean = pf.OnlineFilter(library, method)
    for j in [0, 1, 2, 4, 5]:
        clean.update(t[j], y[j])
    assert online.belief.probabilities == clean.belief.probabilities  # as if never sent


# --------------------------------------------------------------- 5. streams
@pytest.mark.parametrize(
    ("t", "y", "match"),
    [
        (np.nan, [0.0, 0.0, 0.0], "t"),
        (0.5, [np.inf, 0.0, 0.0], "finite"),
        (0.1, [0.0, 0.0, 0.0], "backwards"),
        (0.5, [0.0, 0.0], r"shape \(3,\)"),
        (0.5, [[0.0, 0.0, 0.0]], "y"),
    ],
    ids=["nan-time", "inf-sample", "backwards", "two-dofs", "two-d"],
)
def test_the_onset_detector_refuses_bad_samples_and_stays_unchanged(t, y, match):
    det, twin = pf.OnsetDetector(0.03), pf.OnsetDetector(0.03)
    for j in range(4):
        det.update(0.1 * j, [0.0, 0.0, 0.0])
        twin.update(0.1 * j, [0.0, 0.0, 0.0])
    with pytest.raises((ValueError, TypeError), match=match):
        det.update(t, y)
    for j in range(4, 8):
        assert det.update(0.1 * j, [0.01 * j, 0.0, 0.0]) == twin.update(0.1 * j, [0.01 * j, 0, 0])
    assert det.onset == twin.onset is not None


# ----------------------------------------------------- 6. files people have
def test_a_spreadsheet_csv_with_a_byte_order_mark_reads(tmp_path, toy_data):
    demos = write_demonstrations(tmp_path / "d.csv", {"a": toy_data["plate_handover"][:2]})
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + demos.read_bytes())
    assert len(read_demonstrations(tmp_path / "bom.csv")["a"]) == 2
    session = pf.Session(np.arange(4) * 0.1, np.ones((4, 3))).to_csv(tmp_path / "s.csv")
    (tmp_path / "sbom.csv").write_bytes(b"\xef\xbb\xbf" + session.read_bytes())
    assert pf.Session.from_csv(tmp_path / "sbom.csv").n_samples == 4
    assert pf.Session.load(tmp_path / "sbom.csv").n_samples == 4


@pytest.mark.parametrize("name", ["reach ", " reach", "two\nlines", "", "tab\r"])
def test_task_names_that_would_not_round_trip_are_refused(tmp_path, toy_data, name):
    with pytest.raises(ValueError, match="task names"):
        write_demonstrations(tmp_path / "d.csv", {name: toy_data["plate_handover"][:2]})
    assert not (tmp_path / "d.csv").exists()


def test_a_huge_field_and_bad_text_are_one_line(tmp_path):
    path = tmp_path / "huge.csv"
    path.write_text('task,demo,t,human_0\na,0,0,"' + "1" * 200_000 + '"\n')
    with pytest.raises(ValueError, match="not a CSV table"):
        read_demonstrations(path)
    path.write_text('t,human_0\n0,"' + "1" * 200_000 + '"\n')
    with pytest.raises(ValueError, match="not a CSV row"):
        pf.Session.from_csv(path)
    path.write_bytes(b"t,human_0\n0,\xff\xfe\n")
    with pytest.raises(ValueError, match="UTF-8"):
        pf.Session.from_csv(path)


def test_mcap_errors_name_the_file_and_the_topic(tmp_path):
    writer_module = pytest.importorskip("mcap.writer")
    from phasefilter.io.formats import read_mcap_positions

    for body, match in (
        (b"{not json", "not valid JSON"),
        (b'{"position": [1, 2]}', "3 coordinates"),
    ):
        path = tmp_path / "bad.mcap"
        with open(path, "wb") as handle:
            writer = writer_module.Writer(handle)
            writer.start()
            schema = writer.register_schema("P", "jsonschema", b"{}")
            channel = writer.register_channel("/wrist", "json", schema)
            writer.add_message(channel, 1, body, 1, 0)
            writer.finish()
        with pytest.raises(ValueError, match=match) as info:
            read_mcap_positions(path, "/wrist")
        assert "bad.mcap" in str(info.value) and "'/wrist'" in str(info.value)


# --------------------------------------------------------- 7. the front door
@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("t,human_0,human_1,human_2\n", "no samples"),
        ("t,human_0,human_1,human_2\n0.0,,,\n0.1,,,\n", "no observed sample"),
    ],
    ids=["empty", "all-nan"],
)
def test_a_session_with_nothing_in_it_is_one_line(files, capsys, content, match):
    path = files["dir"] / "empty.csv"
    path.write_text(content)
    command = "filter" if match == "no samples" else "recognize"
    argv = [command, path, "--library", files["lib"]]
    argv += ["-o", files["dir"] / "out"] if command == "filter" else []
    assert match in _one_line_error(*_cli(capsys, *argv))


def test_a_directory_or_a_nan_time_as_input_is_one_line(files, capsys):
    err = _one_line_error(*_cli(capsys, "recognize", files["dir"], "--library", files["lib"]))
    assert "is a directory" in err
    path = files["dir"] / "nan.csv"
    path.write_text("t,human_0,human_1,human_2\n0.0,1,2,3\nnan,1,2,3\n")
    err = _one_line_error(*_cli(capsys, "recognize", path, "--library", files["lib"]))
    assert "must be a finite number, got 'nan'" in err


def test_milliseconds_at_the_command_line_warn(files, capsys, toy_data):
    trial = toy_data["plate_handover"][0]
    path = pf.Session(trial.t[:40:3] * 1000.0, trial.human[:40:3]).to_csv(files["dir"] / "ms.csv")
    with pytest.warns(UserWarning, match="milliseconds"):
        main(["recognize", str(path), "--library", str(files["lib"])])


def test_a_person_faster_than_the_grid_warns_once_with_a_nonzero_std(library, toy_data):
    trial = toy_data["plate_handover"][0]
    online = pf.OnlineFilter(library, "grid")
    # 1.3x faster than the grid's last point, every sample (at 1.5x and every 2nd sample
    # the movement takes 0.6 s and the gate keeps half of it out)
    grids = pf.inference.grid.posterior.alpha_grids([library[n] for n in library.names])
    last = grids[library.names.index("plate_handover")].alphas[-1]
    speedup = 1.3 * last / (library["plate_handover"].duration / trial.duration)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for t, y in zip(trial.t / speedup, trial.human, strict=True):
            belief = online.update(t, y)
    edge = [w for w in caught if "edge of its grid" in str(w.message)]
    assert len(edge) == 1 and "--widen" in str(edge[0].message)
    assert belief.alpha[belief.task].std > 0.0


def test_the_grid_options_reach_the_command_line(files, capsys):
    argv = ["recognize", files["session"], "--library", files["lib"], "--n-alpha", "7"]
    assert _cli(capsys, *argv, "--widen", "2.0")[0] == 0
    assert _cli(capsys, *argv, "--reach", "2.0")[0] == 0
    assert _cli(capsys, *argv, "--spacing", "quantile")[0] == 0
    assert "reach >= 1" in _one_line_error(*_cli(capsys, *argv, "--reach", "0.5"))


# ------------------------------------------- 8. formats at the command line and in time
def test_an_mcap_session_at_the_command_line_and_beliefs_on_its_clock(files, capsys, toy_data):
    writer_module = pytest.importorskip("mcap.writer")
    from phasefilter.io.formats import BELIEF_TOPIC, read_beliefs_mcap

    trial = toy_data["plate_handover"][0]
    start = 1_700_000_000 * 10**9
    path = files["dir"] / "take.mcap"
    with open(path, "wb") as handle:
        writer = writer_module.Writer(handle)
        writer.start()
        schema = writer.register_schema("P", "jsonschema", b"{}")
        channel = writer.register_channel("/wrist", "json", schema)
        for j in range(0, 60, 3):
            stamp = start + int(round(trial.t[j] * 1e9))
            sec, nanosec = divmod(stamp, 10**9)
            body = {
                "header": {"stamp": {"sec": sec, "nanosec": nanosec}},
                "position": list(map(float, trial.human[j])),
            }
            log_time = stamp + 5 * 10**6  # the recorder logs 5 ms late
            writer.add_message(channel, log_time, json.dumps(body).encode(), log_time, j)
        writer.finish()
    out = files["dir"] / "beliefs"
    argv = ["filter", path, "--topic", "/wrist", "--library", files["lib"], "-o", out, "--mcap"]
    assert _cli(capsys, *argv)[0] == 0
    messages = read_beliefs_mcap(out.with_suffix(".mcap"))[BELIEF_TOPIC]
    np.testing.assert_allclose([m["t"] for m in messages], trial.t[0:60:3], atol=1e-9)
    from mcap.reader import make_reader  # the beliefs' clock is the sensor's header.stamp

    with open(out.with_suffix(".mcap"), "rb") as handle:
        stamps = [
            m.log_time for _, c, m in make_reader(handle).iter_messages() if c.topic == BELIEF_TOPIC
        ]
    want = start + np.round(trial.t[0:60:3] * 1e9).astype(np.int64)
    assert np.abs(np.array(stamps, dtype=np.int64) - want).max() <= 1
    err = _one_line_error(*_cli(capsys, "recognize", path, "--library", files["lib"]))
    assert "--topic" in err


@pytest.mark.filterwarnings("ignore:No analog data")
def test_a_c3d_session_at_the_command_line(files, capsys, toy_data):
    pytest.importorskip("c3d")
    from tests.io.test_formats import _write_c3d

    trial = toy_data["plate_handover"][0]
    wrist_mm = 1000.0 * trial.human[:60:2]
    path = files["dir"] / "take.c3d"
    _write_c3d(path, wrist_mm, np.zeros_like(wrist_mm), rate=25.0)
    argv = ["recognize", path, "--library", files["lib"]]
    assert "--marker" in _one_line_error(*_cli(capsys, *argv))
    code = main([str(a) for a in [*argv, "--marker", "RWRIST"]])
    assert code == 0 and "most probable: plate_handover" in capsys.readouterr().out


def test_a_stream_the_gate_keeps_out_says_so(library, toy_data):
    """A stream 30 cm off the demonstrations' frame: gated, and a warning says why."""
    trial = toy_data["plate_handover"][0]
    online = pf.OnlineFilter(library)
    with pytest.warns(UserWarning, match="outliers for every task"):
        for t, y in zip(trial.t[:60:2], trial.human[:60:2] + 0.3, strict=True):
            belief = online.update(t, y)
    assert belief.n_outliers > belief.n_samples // 2
