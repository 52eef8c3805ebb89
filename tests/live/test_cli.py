"""``phasefilter serve`` and ``phasefilter stream`` as processes: SIGTERM, one-line refusals."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import pytest

import phasefilter as pf
from phasefilter.cli import main
from phasefilter.io.formats import read_beliefs_mcap
from phasefilter.live import LslPlayer
from tests.live.conftest import stream_at_rest

pytest.importorskip("pylsl")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "phasefilter", *args]


def _stream_and_serve(library_path, name, record, mcap, rows):
    """A simulated stream and ``serve --record --mcap`` on it, once ``rows`` are recorded."""
    stream = subprocess.Popen(
        _cli("stream", "--toy", "--name", name, "--rest", "0.5", "--loops", "0"),
        stderr=subprocess.DEVNULL,
    )
    serve = subprocess.Popen(
        _cli(
            "serve",
            "--library",
            str(library_path),
            "--input",
            f"lsl:{name}",
            "--record",
            str(record),
            "--mcap",
            str(mcap),
            "--lsl-prefix",
            "",
            "--duration",
            "60",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    csv = record / "trial-001.csv"
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        if csv.exists() and csv.read_text().count("\n") > rows:
            break
        time.sleep(0.1)
    return stream, serve, csv


@pytest.mark.slow  # two processes in real time
def test_sigterm_mid_session_leaves_a_readable_recording(live_library, unique_name, tmp_path):
    library = live_library.save(tmp_path / "lib.npz")
    record, mcap = tmp_path / "rec", tmp_path / "beliefs.mcap"
    stream, serve, csv = _stream_and_serve(library, unique_name, record, mcap, 80)
    try:
        serve.send_signal(signal.SIGTERM)
        out, err = serve.communicate(timeout=10.0)
    finally:
        stream.terminate()
        stream.wait(10.0)
        if serve.poll() is None:
            serve.kill()
    assert serve.returncode == 0, err
    n_served = int(re.search(r"^(\d+) samples", out, re.M).group(1))
    session = pf.Session.load(csv)
    assert n_served - 1 <= session.n_samples <= n_served  # at most the last sample lost
    assert session.n_samples > 70
    beliefs = read_beliefs_mcap(mcap)["/phasefilter/belief"]  # the file was finished
    assert n_served - 1 <= len(beliefs) <= n_served


@pytest.mark.slow  # two processes in real time
def test_sigkill_leaves_a_readable_recording_mcap_and_trial_summary(
    live_library, unique_name, tmp_path
):
    import json
    import warnings

    library = live_library.save(tmp_path / "lib.npz")
    record, mcap = tmp_path / "rec", tmp_path / "beliefs.mcap"
    stream, serve, csv = _stream_and_serve(library, unique_name, record, mcap, 120)
    try:
        time.sleep(1.0)  # more than the MCAP flush period
        serve.kill()
        serve.wait(10.0)
    finally:
        stream.terminate()
        stream.wait(10.0)
    session = pf.Session.load(csv)
    assert session.n_samples > 100
    summary = json.loads((record / "trial-001.json").read_text())  # written at the start
    assert summary["trial"] == 1 and summary["csv"] == "trial-001.csv"
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        beliefs = read_beliefs_mcap(mcap)["/phasefilter/belief"]
    # the messages up to the last flush (0.5 s at 50 Hz: at most ~25 + the last chunk missing)
    assert session.n_samples - 60 <= len(beliefs) <= session.n_samples + 5


def test_serve_refuses_a_stream_with_the_wrong_channel_count(
    live_library, unique_name, tmp_path, capsys
):
    library = live_library.save(tmp_path / "lib.npz")
    t, y = stream_at_rest(live_library.names[0], seed=41)
    player = LslPlayer(t, y[:, :2], unique_name)
    code = main(["serve", "--library", str(library), "--input", f"lsl:{unique_name}"])
    player.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert any(
        re.search(r"phasefilter serve: error: .* has 2 channels; the library expects 3", line)
        for line in err
    )


def test_serve_refuses_outputs_it_would_overwrite(live_library, tmp_path, capsys):
    library = live_library.save(tmp_path / "lib.npz")
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "trial-001.csv").write_text("kept\n")
    code = main(
        [
            "serve",
            "--library",
            str(library),
            "--input",
            "lsl:none",
            "--record",
            str(tmp_path / "rec"),
        ]
    )
    assert code == 2 and "already holds a recording" in capsys.readouterr().err
    assert (tmp_path / "rec" / "trial-001.csv").read_text() == "kept\n"
    code = main(["serve", "--library", str(library), "--input", "lsl:none", "--mcap", str(library)])
    assert code == 2 and "it is the input" in capsys.readouterr().err
