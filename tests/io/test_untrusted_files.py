"""Files we did not write: tampered headers, missing checksums, zip bombs, and fuzzed mutants.

Every reader either loads a mutant or refuses it with a ``ValueError`` / ``OSError`` whose
message names the file: never another exception type, never a hang.
"""

from __future__ import annotations

import io
import json
import time
import warnings
import zipfile

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core import archive
from phasefilter.io.demonstrations import read_demonstrations, write_demonstrations

N_MUTANTS = 200
MAX_SECONDS = 5.0


def _members(path):
    with zipfile.ZipFile(path) as bundle:
        return {info.filename: bundle.read(info) for info in bundle.infolist()}


def _header(path) -> dict:
    raw = np.load(io.BytesIO(_members(path)["__header__.npy"]), allow_pickle=False)
    return json.loads(raw.tobytes().decode("utf-8"))


def _rewrite(path, header: dict | None = None, arrays: dict | None = None) -> None:
    """Write the file again with another header and/or arrays, checksums left as they were."""
    members = _members(path)
    out = {}
    for name, data in members.items():
        key = name.removesuffix(".npy")
        out[key] = np.load(io.BytesIO(data), allow_pickle=False)
    if header is not None:
        out["__header__"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    for key, value in (arrays or {}).items():
        out[key] = value
    with open(path, "wb") as handle:
        np.savez(handle, **out)


@pytest.fixture()
def library_file(library, tmp_path):
    return library.save(tmp_path / "library.npz")


def test_swapped_task_names_in_the_header_are_refused(library, library_file):
    header = _header(library_file)
    header["names"] = header["names"][::-1]
    _rewrite(library_file, header)
    with pytest.raises(ValueError, match="header fails its checksum"):
        pf.TaskLibrary.load(library_file)


@pytest.mark.parametrize("field", ["basis_width", "alpha_prior", "onset_threshold"])
def test_any_changed_header_number_is_refused(library_file, field):
    header = _header(library_file)
    meta = header["models"][0]
    changed = False
    for key, value in meta.items():
        if field.split("_")[0] in key and isinstance(value, int | float) and value:
            meta[key] = value * 1000.0
            changed = True
    if not changed:  # the field is nested (a list or dict): change the first number found
        blob = json.dumps(meta)
        number = next(tok for tok in blob.replace(",", " ").split() if tok[0].isdigit())
        meta = json.loads(blob.replace(number, str(float(number.rstrip("}]")) * 1000), 1))
        header["models"][0] = meta
    _rewrite(library_file, header)
    with pytest.raises(ValueError, match="header fails its checksum"):
        pf.TaskLibrary.load(library_file)


def test_a_file_without_checksums_is_refused_unless_the_user_says_so(library, library_file):
    header = _header(library_file)
    del header["checksums"]
    name = library.names[0]
    k = library.names.index(name)
    tripled = np.load(io.BytesIO(_members(library_file)[f"task{k}/mean.npy"])) * 3.0
    _rewrite(library_file, header, {f"task{k}/mean": tripled})
    with pytest.raises(ValueError, match="no checksums.*verify=False"):
        pf.TaskLibrary.load(library_file)
    with pytest.warns(UserWarning, match="without verifying"):
        loaded = pf.TaskLibrary.load(library_file, verify=False)
    np.testing.assert_allclose(loaded[name].mean, 3.0 * library[name].mean)


def test_the_command_line_refuses_it_in_one_line_and_loads_it_with_no_verify(
    library_file, toy_data, tmp_path, capsys
):
    from phasefilter.cli import main

    header = _header(library_file)
    del header["header_checksum"]
    _rewrite(library_file, header)
    trial = toy_data["plate_handover"][0]
    session = pf.Session(trial.t[:20], trial.human[:20]).to_csv(tmp_path / "s.csv")
    assert main(["recognize", str(session), "--library", str(library_file)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--no-verify" in err[0] and "library.npz" in err[0]
    with pytest.warns(UserWarning, match="without verifying"):
        code = main(["recognize", str(session), "--library", str(library_file), "--no-verify"])
    assert code == 0


def test_a_member_that_inflates_far_beyond_its_size_is_refused_before_it_is_read(tmp_path):
    path = archive.save_archive(tmp_path / "bomb", "Session", 2, {"t": np.zeros(3)})
    members = _members(path)
    zeros = np.zeros(64 * 2**20 // 8)
    buffer = io.BytesIO()
    np.save(buffer, zeros)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as bundle:
        for name, data in members.items():
            bundle.writestr(name, data)
        bundle.writestr(zipfile.ZipInfo("y.npy"), buffer.getvalue(), zipfile.ZIP_DEFLATED)
    assert path.stat().st_size < 2**20
    with pytest.raises(ValueError, match=r"inflates \d+-fold"):
        archive.load_archive(path, "Session", (2,))


# ------------------------------------------------------------------------------- fuzzing
def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One seeded mutation: flipped bytes, a cut, a duplicated or deleted chunk, junk."""
    buf = bytearray(data)
    kind = rng.integers(6)
    n = len(buf)
    if kind == 0:  # flip 1-8 random bytes
        for i in rng.integers(0, n, rng.integers(1, 9)):
            buf[i] ^= int(rng.integers(1, 256))
    elif kind == 1:  # cut
        del buf[int(rng.integers(0, n)) :]
    elif kind == 2:  # duplicate a chunk
        i = int(rng.integers(0, n))
        buf[i:i] = buf[i : i + int(rng.integers(1, 64))]
    elif kind == 3:  # delete a chunk
        i = int(rng.integers(0, n))
        del buf[i : i + int(rng.integers(1, 64))]
    elif kind == 4:  # junk inserted
        i = int(rng.integers(0, n))
        buf[i:i] = rng.integers(0, 256, int(rng.integers(1, 32))).astype(np.uint8).tobytes()
    else:  # a digit or a structural character changed (the text formats' sore points)
        text_positions = [i for i, b in enumerate(buf) if chr(b) in '0123456789.,:{}[]"-e\n']
        for i in rng.choice(text_positions, size=min(3, len(text_positions)), replace=False):
            buf[i] = ord(rng.choice(list('0123456789.,:{}[]"-e\nx ')))
    return bytes(buf)


def _fuzz(original, read, suffix, tmp_path, seed):
    rng = np.random.default_rng(seed)
    data = original.read_bytes()
    outcomes = {"loaded": 0, "refused": 0}
    for k in range(N_MUTANTS):
        path = tmp_path / f"mutant{k}{suffix}"
        path.write_bytes(_mutate(data, rng))
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                read(path)
            outcomes["loaded"] += 1
        except (ValueError, OSError) as exc:
            assert path.name in str(exc), f"mutant {k}: {type(exc).__name__}: {exc}"
            outcomes["refused"] += 1
        elapsed = time.perf_counter() - start
        assert elapsed < MAX_SECONDS, f"mutant {k} took {elapsed:.1f} s"
        path.unlink()
    assert outcomes["refused"] > 0
    return outcomes


@pytest.mark.slow  # 200 mutants
def test_fuzzed_libraries(library_file, tmp_path):
    _fuzz(library_file, pf.TaskLibrary.load, ".npz", tmp_path, 1)


@pytest.mark.slow  # 200 mutants
def test_fuzzed_models(library, tmp_path):
    path = library[library.names[0]].save(tmp_path / "model.npz")
    _fuzz(path, pf.InteractionProMP.load, ".npz", tmp_path, 2)


@pytest.mark.slow  # 200 mutants
def test_fuzzed_session_archives_and_csvs(toy_data, tmp_path):
    trial = toy_data["screw_handover"][0]
    session = pf.Session(trial.t[:30], trial.human[:30], {"who": "fuzz"}, trial.robot[:30])
    _fuzz(session.save(tmp_path / "s.npz"), pf.Session.load, ".npz", tmp_path, 3)
    _fuzz(session.to_csv(tmp_path / "s.csv"), pf.Session.load, ".csv", tmp_path, 4)
    _fuzz(tmp_path / "s.csv", pf.Session.from_csv, ".csv", tmp_path, 5)


@pytest.mark.slow  # 200 mutants
def test_fuzzed_demonstration_tables(toy_data, tmp_path):
    small = {name: demos[:2] for name, demos in toy_data.items()}
    path = write_demonstrations(tmp_path / "demos.csv", small)
    _fuzz(path, read_demonstrations, ".csv", tmp_path, 6)


def test_the_mutator_changes_every_mutant():
    rng = np.random.default_rng(0)
    data = bytes(range(256)) * 4
    assert all(_mutate(data, rng) != data for _ in range(100))


# ----------------------------------------------------------------- motion capture and logs
def _c3d_file(path, n_frames=40):
    c3d = pytest.importorskip("c3d")
    writer = c3d.Writer(point_rate=100.0)
    writer.set_point_labels(["HEAD", "RWRIST"])
    frames = []
    for j in range(n_frames):
        points = np.zeros((2, 5), dtype=np.float32)
        points[1, :3] = [500.0 + j, 20.0, 1000.0]
        frames.append((points, np.zeros((0, 0), dtype=np.float32)))
    writer.add_frames(frames)
    with open(path, "wb") as handle:
        writer.write(handle)
    return path


def _positions_mcap(path, stamps_ns, body=lambda j: {"x": 0.1 * j, "y": 0.0, "z": 1.0}):
    mcap_writer = pytest.importorskip("mcap.writer")
    with open(path, "wb") as handle:
        writer = mcap_writer.Writer(handle)
        writer.start()
        schema = writer.register_schema("Point", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/wrist", "json", schema)
        for j, stamp in enumerate(stamps_ns):
            writer.add_message(channel, stamp, json.dumps(body(j)).encode(), stamp, j)
        writer.finish()
    return path


@pytest.mark.slow  # 200 mutants
def test_fuzzed_c3d_files(tmp_path):
    from phasefilter.io.formats import read_c3d_marker

    path = _c3d_file(tmp_path / "trial.c3d")
    _fuzz(path, lambda p: read_c3d_marker(p, "RWRIST"), ".c3d", tmp_path, 7)


def test_a_truncated_c3d_file_warns_that_frames_are_missing(tmp_path):
    from phasefilter.io.formats import read_c3d_marker

    path = _c3d_file(tmp_path / "trial.c3d", n_frames=40)
    data = path.read_bytes()
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: len(data) - 10 * 2 * 4 * 4])  # the last ten frames' points
    with pytest.warns(UserWarning, match="declares 40 frames but holds"):
        t, xyz = read_c3d_marker(cut, "RWRIST")
    assert 0 < t.size < 40


@pytest.mark.slow  # 200 mutants
def test_fuzzed_mcap_files(tmp_path):
    from phasefilter.io.formats import read_beliefs_mcap, read_mcap_positions

    path = _positions_mcap(tmp_path / "bag.mcap", [int(1e9 + 1e7 * j) for j in range(30)])
    _fuzz(path, lambda p: read_mcap_positions(p, "/wrist"), ".mcap", tmp_path, 8)
    _fuzz(path, read_beliefs_mcap, ".mcap", tmp_path, 9)


def test_extreme_mcap_times_read_without_overflow(tmp_path):
    """Log times up to 2**64 - 1 (valid MCAP) and stamps in milliseconds: finite seconds."""
    from phasefilter.io.formats import read_mcap_positions

    path = _positions_mcap(tmp_path / "late.mcap", [0, 2**64 - 1])
    session = read_mcap_positions(path, "/wrist")
    assert session.t[-1] == pytest.approx((2**64 - 1) * 1e-9)

    def millis(j):  # header.stamp.sec written in milliseconds
        stamp = {"sec": 1_700_000_000_000 + 10 * j, "nanosec": 0}
        return {"header": {"stamp": stamp}, "x": 0.0, "y": 0.0, "z": 1.0}

    path = _positions_mcap(tmp_path / "ms.mcap", [j * 10**7 for j in range(5)], millis)
    session = read_mcap_positions(path, "/wrist")
    np.testing.assert_allclose(np.diff(session.t), 10.0)  # what the stamps say
    assert session.metadata["start_time_ns"] == 1_700_000_000_000 * 10**9
