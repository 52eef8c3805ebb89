"""Your own data in: the demonstration CSV, and the train / recognize commands."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.cli import main
from phasefilter.io.demonstrations import read_demonstrations, write_demonstrations
from phasefilter.io.nuisi import load_nuisi


@pytest.fixture()
def demo_csv(tmp_path, toy_data):
    return write_demonstrations(tmp_path / "demos.csv", toy_data)


def test_csv_round_trip(demo_csv, toy_data):
    back = read_demonstrations(demo_csv)
    assert list(back) == list(toy_data)
    for name, demos in toy_data.items():
        assert len(back[name]) == len(demos)
        for a, b in zip(back[name], demos, strict=True):
            np.testing.assert_array_equal(a.t, b.t)
            np.testing.assert_array_equal(a.human, b.human)
            np.testing.assert_array_equal(a.robot, b.robot)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("t,demo,task,human_0\n", "start with task,demo,t"),
        ("task,demo,t,x\n", "human_\\* columns"),
        ("task,demo,t,human_0\na,0,0.0,1.0\na,0,zero,1.0\n", "non-numeric cell in task 'a'"),
        ("task,demo,t,human_0\na,0,0.0,1.0\na,0,0.0,2.0\n", "t strictly increasing"),
        ("task,demo,t,human_0\na,0,0.0\n", "line 2 has 3 cells"),
        ("task,demo,t,human_0\n", "no samples"),
    ],
)
def test_bad_csv_is_a_clear_error(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_demonstrations(path)


def test_train_then_recognize(demo_csv, tmp_path, toy_data, capsys):
    out = tmp_path / "lib"
    assert main(["train", str(demo_csv), "-o", str(out)]) == 0
    library = pf.TaskLibrary.load(out)
    assert library.names == tuple(toy_data)
    trial = toy_data["screw_handover"][0]
    pf.Session(trial.t[:60:3], trial.human[:60:3]).to_csv(tmp_path / "partial.csv")
    capsys.readouterr()
    assert main(["recognize", str(tmp_path / "partial.csv"), "--library", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "most probable: screw_handover" in printed
    fixed = tmp_path / "fixed"  # --noise-time, --coupling: given instead of auto
    argv = ["train", str(demo_csv), "-o", str(fixed), "--noise-time", "0.25", "--coupling", "0.5"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "noise_time 0.25 s, coupling 0.5" in printed
    assert {m.info["coupling"] for _, m in pf.TaskLibrary.load(fixed).items()} == {0.5}
    with pytest.raises(SystemExit):  # not a number: argparse's usage error
        main(["train", str(demo_csv), "-o", str(tmp_path / "bad"), "--coupling", "big"])
    assert "expected 'auto' or a number in [0, 1]" in capsys.readouterr().err
    time = pf.TaskLibrary.load(fixed)[library.names[0]].info["task_time"]
    assert f"tempered with task_time {time:.3g} s" in printed
    assert {m.noise_time for _, m in pf.TaskLibrary.load(fixed).items()} == {0.25}


def test_cli_errors_are_one_line_without_traceback(tmp_path):
    runs = [
        ["recognize", str(tmp_path / "missing.csv"), "--library", str(tmp_path / "none")],
        ["demo", "--fraction", "0.3"],
        ["train", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "x")],
        ["experiment", "no_such_script"],
    ]
    for args in runs:
        proc = subprocess.run(
            [sys.executable, "-m", "phasefilter.cli", *args], capture_output=True, text=True
        )
        assert proc.returncode == 2, proc
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    version = subprocess.run(
        [sys.executable, "-m", "phasefilter.cli", "--version"], capture_output=True, text=True
    )
    assert version.stdout.startswith("phasefilter ")


def test_simulate_train_filter(tmp_path, capsys):
    data = tmp_path / "sim.csv"
    assert main(["simulate", "-o", str(data), "--seed", "4"]) == 0
    demos = read_demonstrations(data)
    assert [len(d) for d in demos.values()] == [15, 20, 13]
    assert main(["train", str(data), "-o", str(tmp_path / "lib")]) == 0
    trial = demos["plate_handover"][0]
    pf.Session(trial.t[::4], trial.human[::4]).save(tmp_path / "session")
    out = tmp_path / "beliefs" / "run"
    args = ["filter", str(tmp_path / "session.npz"), "--library", str(tmp_path / "lib.npz")]
    assert main([*args, "-o", str(out)]) == 2  # a missing folder is not created
    assert "does not exist" in capsys.readouterr().err
    out.parent.mkdir()
    code = main(
        [
            "filter",
            str(tmp_path / "session.npz"),
            "--library",
            str(tmp_path / "lib.npz"),
            "-o",
            str(out),
            "--method",
            "kalman",
            "--mcap",
        ]
    )
    assert code == 0
    rows = (out.with_suffix(".csv")).read_text().splitlines()
    assert rows[0].startswith("t,p_plate_handover") and len(rows) == 1 + trial.t[::4].size
    last = np.array(rows[-1].split(","), dtype=float)
    assert rows[0].endswith(",robot_6") and last.size == 1 + 3 + 3 * 4 + 7
    online = pf.OnlineFilter(pf.TaskLibrary.load(tmp_path / "lib.npz"), "kalman")
    for t, y in zip(trial.t[::4], trial.human[::4], strict=True):
        online.update(t, y)
    robot = online.predict_robot_mean([trial.t[::4][-1]])[0]
    np.testing.assert_allclose(last[-7:], robot, rtol=1e-5, atol=1e-6)  # the CSV's 6 digits
    probs = last[1:4]
    assert probs.sum() == pytest.approx(1.0, abs=1e-4) and np.argmax(probs) == 0
    assert out.with_suffix(".png").stat().st_size > 0
    pytest.importorskip("mcap")
    from phasefilter.io.formats import BELIEF_TOPIC, ROBOT_TOPIC, read_beliefs_mcap

    messages = read_beliefs_mcap(out.with_suffix(".mcap"))
    assert len(messages[BELIEF_TOPIC]) == len(messages[ROBOT_TOPIC]) == len(rows) - 1


def test_filter_takes_the_onset_step_of_the_grid_and_the_mixture(tmp_path, capsys):
    """``--onset-step 0`` is the paper's grid (clock at the onset); the default is latent."""
    data = tmp_path / "sim.csv"
    assert main(["simulate", "-o", str(data), "--seed", "2"]) == 0
    assert main(["train", str(data), "-o", str(tmp_path / "lib")]) == 0
    library = pf.TaskLibrary.load(tmp_path / "lib.npz")
    trial = read_demonstrations(data)["screw_handover"][1]
    rest = np.repeat(trial.human[:1], 15, axis=0)  # the clock started 0.6 s early
    t = np.concatenate([0.04 * np.arange(15), 0.6 + trial.t[::2]])
    y = np.concatenate([rest, trial.human[::2]])
    pf.Session(t, y).save(tmp_path / "session")
    args = ["filter", str(tmp_path / "session.npz"), "--library", str(tmp_path / "lib.npz")]
    for step, name in ((None, "latent"), (0.0, "paper")):
        extra = [] if step is None else ["--onset-step", str(step)]
        assert main([*args, "-o", str(tmp_path / name), *extra]) == 0
        last = np.array(
            (tmp_path / f"{name}.csv").read_text().splitlines()[-1].split(","), dtype=float
        )
        online = pf.OnlineFilter(library, **({} if step is None else {"onset_step": step}))
        for tj, yj in zip(t, y, strict=True):
            online.update(tj, yj)
        robot = online.predict_robot_mean([t[-1]])[0]
        np.testing.assert_allclose(last[-7:], robot, rtol=1e-5, atol=1e-6)
    rows = [(tmp_path / f"{n}.csv").read_text().splitlines()[-1] for n in ("latent", "paper")]
    assert rows[0] != rows[1]  # the early clock tells them apart
    assert main([*args, "-o", str(tmp_path / "bad"), "--onset-step", "-1"]) == 2
    # the mixture takes it too (its latent onset's lattice); the Kalman filter has none
    mixture = [*args, "--method", "mixture", "--onset-step", "0.2", "-o", str(tmp_path / "m")]
    assert main(mixture) == 0
    last = np.array((tmp_path / "m.csv").read_text().splitlines()[-1].split(","), dtype=float)
    online = pf.OnlineFilter(library, "mixture", onset_step=0.2)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    np.testing.assert_allclose(last[-7:], online.predict_robot_mean([t[-1]])[0], atol=1e-6)
    kalman = [*args, "--method", "kalman", "--onset-step", "0.2", "-o", str(tmp_path / "k")]
    assert main(kalman) == 2
    assert "onset_step" in capsys.readouterr().err


@pytest.mark.slow
def test_experiment_command_runs_a_script(tmp_path, capsys):
    code = main(["experiment", "time_warp", "--quick", "--out", str(tmp_path)])
    assert code == 0
    assert (tmp_path / "time_warp.md").exists()


def test_nuisi_repack_recipe_gives_what_the_loader_reads(tmp_path):
    """A file in the original layout (object arrays of (n_frames, 72)) through the recipe."""
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "experiments" / "data" / "repack_nuisi.py"
    spec = importlib.util.spec_from_file_location("repack_nuisi", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rng = np.random.default_rng(0)
    lengths = {"train": [30, 25, 40, 35], "test": [20, 28]}
    labels = {"train": [0, 1, 2, 3], "test": [1, 3]}
    original = {}
    for part in ("train", "test"):
        seqs = np.empty(len(lengths[part]), dtype=object)
        for i, n in enumerate(lengths[part]):
            seqs[i] = rng.normal(size=(n, 72))
        original[f"{part}_data"] = seqs
        original[f"{part}_labels"] = np.array(labels[part], dtype=float)
    np.savez(tmp_path / "traj_data.npz", **original)
    out = module.main([str(tmp_path / "traj_data.npz"), "-o", str(tmp_path / "nuisi_v2.npz")])
    demos, got_labels, split, names = load_nuisi(out, observed="agent2")
    assert got_labels.tolist() == labels["train"] + labels["test"]
    assert split.tolist() == ["train"] * 4 + ["test"] * 2
    first = original["test_data"][1]  # the last recording: agent 2's wrist is joint 12 of 12
    np.testing.assert_array_equal(demos[-1].human, first[:, 36 + 33 : 36 + 36])
    np.testing.assert_array_equal(demos[-1].robot, first[:, 24:36])  # agent 1's right arm
    assert names == list(module.CLASS_NAMES)


def test_a_missing_extra_is_named(monkeypatch, capsys):
    """Without pybullet the demo says which extra to install (the import is made to fail)."""
    import phasefilter.cli.demo

    def no_pybullet(**kwargs):
        raise ModuleNotFoundError("No module named 'pybullet'", name="pybullet")

    monkeypatch.setattr(phasefilter.cli.demo, "run_sim_demo", no_pybullet)
    assert main(["demo"]) == 2
    err = capsys.readouterr().err
    assert 'pip install "phasefilter[sim]"' in err and len(err.strip().splitlines()) == 1


def test_smooth_offers_every_smoother_method():
    from phasefilter import cli
    from phasefilter.inference.smoother import METHODS

    assert set(cli.SMOOTH_METHODS) == set(METHODS)
