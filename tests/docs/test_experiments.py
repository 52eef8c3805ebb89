"""Smoke tests: the --quick version of every experiment script runs and writes its results.

Marked ``experiment``: they exercise the experiment scripts, not the package, so ``make test``
leaves them out and ``make experiments-smoke`` (or ``pytest -m experiment``) runs them.
"""

import importlib
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import phasefilter as pf
from experiments.harness.coverage import CASES
from phasefilter.inference import DEFAULT_METHOD, estimator_names
from phasefilter.sim.observe import MOCAP_NOISE

pytestmark = [pytest.mark.slow, pytest.mark.experiment]

ROOT = Path(__file__).resolve().parents[2]


def load(name):
    return importlib.import_module(f"experiments.{name}")


def table_rows(table: str) -> list[list[str]]:
    lines = [line for line in table.splitlines() if line.startswith("|")][2:]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines]


def first_number(cell: str) -> float:
    return float(re.match(r"-?[\d.]+", cell).group())


def test_fig4(tmp_path):
    table = load("fig4_screwdriver").main(["--quick", "--out", str(tmp_path)])
    rows = table_rows(table)
    assert [r[0] for r in rows] == [
        "time-aligned, end",
        "phase, 5 samples in 25%",
        "phase, 5 samples in 50%",
    ]
    assert all(np.isfinite(first_number(r[2])) for r in rows)
    assert (tmp_path / "fig4_screwdriver.png").stat().st_size > 10_000
    assert "hold screwdriver" in (tmp_path / "fig4_screwdriver.md").read_text()


def test_fig5(tmp_path):
    rows = table_rows(load("fig5_handover").main(["--quick", "--out", str(tmp_path)]))
    assert len(rows) == 1 + 3 * 4
    errors = {(r[0], r[1]): first_number(r[3]) for r in rows}
    assert all(np.isfinite(v) and v >= 0 for v in errors.values())
    # more observed, better: the paper's shape, with a margin for 3 folds
    paper = "paper: plugin rule, MAP alpha"
    assert errors[paper, "80%"] < errors[paper, "10%"]
    assert (tmp_path / "fig5_handover.png").exists()


def test_alpha_samples(tmp_path):
    rows = table_rows(load("alpha_samples").main(["--quick", "--out", str(tmp_path)]))
    assert [(r[0], r[1]) for r in rows] == [
        (spacing, size) for spacing in ("log", "quantile") for size in ("2", "5", "25")
    ]
    assert all(np.isfinite(first_number(r[2])) for r in rows)
    for first, last in ((rows[0], rows[2]), (rows[3], rows[5])):  # alpha error falls with A
        assert first_number(last[3]) < first_number(first[3])


def test_timing(tmp_path):
    rows = table_rows(load("timing").main(["--quick", "--out", str(tmp_path)]))
    assert rows[0][0] == "batch recognize + predict" and first_number(rows[0][2]) > 0
    assert len(rows) == 1 + 2 * len(estimator_names())


def test_reaction_time(tmp_path):
    rows = table_rows(load("reaction_time").main(["--quick", "--out", str(tmp_path)]))
    assert [r[0] for r in rows] == ["plate_handover", "screw_handover", "hold_screwdriver", "all"]
    assert first_number(rows[-1][7]) > 0  # the handover happens sooner than when waiting
    assert first_number(rows[-1][10]) > 0  # ... also than the fastest waiting robot
    assert first_number(rows[-1][9]) < first_number(rows[-1][6])  # fastest beats replay
    assert 0 <= first_number(rows[-1][15]) <= 100  # steps in which the limits acted [%]
    assert (tmp_path / "reaction_time.png").exists() and (tmp_path / "tradeoff.png").exists()


def test_time_warp(tmp_path):
    module = load("time_warp")
    rows = table_rows(module.main(["--quick", "--out", str(tmp_path)]))
    assert len(rows) == len(module.CONDITIONS) * len(estimator_names())
    assert all(np.isfinite(first_number(r[3])) for r in rows)


def test_nuisi_quick_recognises_above_chance(tmp_path):
    module = load("nuisi")
    if not module.DEFAULT_DATA.exists():
        pytest.skip(f"NuiSI data not at {module.DEFAULT_DATA}")
    body = module.main(["--quick", "--out", str(tmp_path)])
    accuracy = table_rows(body.split("observed fraction:")[1].split("Partner error")[0])
    defaults = [r for r in accuracy if r[0].startswith("defaults")]
    # 4 tasks: chance is 0.25; at 50 % observed the defaults must reach 0.6 on the subset
    assert defaults and all(first_number(r[2]) >= 0.6 for r in defaults)
    section = body.split("RMSE [cm]:")[1].split("## Protocol 2")[0]
    errors = table_rows(section.split("Where the error lives")[0])
    assert errors and all(np.isfinite(first_number(r[3])) for r in errors)
    # the decomposition per action: every forecast row, every cell a number
    where = table_rows(section.split("Where the error lives")[1])
    assert [r[0] for r in where][:2] == [
        "the estimator",
        "no data: prior mean averaged over the alpha prior",
    ]
    assert all(np.isfinite(first_number(c)) for r in where for c in r[1:])
    # the references at the true timing: the prior (column 5), and the weights conditioned on
    # the samples seen (column 6), which have seen them: not the prior's numbers
    assert all(np.isfinite(first_number(r[6])) for r in errors)
    assert any(r[5] != r[6] for r in errors)
    authors = table_rows(body.split("## Protocol 2")[1].split("![")[0])
    assert authors and all(first_number(r[3]) > 0 for r in authors)
    assert all(first_number(r[-1]) > 0 and r[-1] != r[-2] for r in authors)
    assert (tmp_path / "nuisi.md").exists() and (tmp_path / "nuisi_recognition.png").exists()


def test_nuisi_mixture_quick_gives_every_cell_of_every_variant(tmp_path):
    module = load("nuisi_mixture")
    if not module.nuisi.DEFAULT_DATA.exists():
        pytest.skip(f"NuiSI data not at {module.nuisi.DEFAULT_DATA}")
    rows = table_rows(module.main(["--quick", "--out", str(tmp_path)]))
    assert [r[0] for r in rows] == [module.VARIANTS[i][0] for i in module.QUICK] + list(
        module.REFERENCES
    )
    # the conditioned reference has seen the frames: it is not the prior
    assert rows[-1][1:] != rows[-2][1:]
    assert all(len(r) == 1 + 2 and all(first_number(c) > 0 for c in r[1:]) for r in rows)
    assert (tmp_path / "nuisi_mixture.md").exists()


def test_nuisi_variant_never_writes_over_the_default_table(tmp_path):
    module = load("nuisi")
    if not module.DEFAULT_DATA.exists():
        pytest.skip(f"NuiSI data not at {module.DEFAULT_DATA}")
    argv = ["--quick", "--out", str(tmp_path), "--authors-only", "--noise-scale", "4"]
    body = module.main(argv + ["--reach", "2", "--noise-time", "0"])
    assert "Protocol 1" not in body and "--noise-scale 4 --reach 2 --noise-time 0" in body
    assert [p.name for p in tmp_path.iterdir()] == [
        "nuisi_quick_authors-only_noise-scale4_reach2_noise-time0.md"
    ]
    authors = table_rows(body.split("## Protocol 2")[1])
    assert authors and all(first_number(r[3]) > 0 for r in authors)
    with pytest.raises(SystemExit):
        module.main(argv[:-1] + ["0"])
    with pytest.raises(SystemExit):
        module.main(argv + ["--noise-time", "-1"])


def test_calibration(tmp_path):
    module = load("calibration")
    table = module.main(["--quick", "--out", str(tmp_path)])
    rows = table_rows(table)
    assert len(rows) == len(CASES) * len(module.METHODS) > len(CASES) * len(estimator_names())
    assert all(0.0 <= first_number(r[3]) <= 1.0 for r in rows)
    assert (tmp_path / "calibration.md").exists()


def test_smoothing(tmp_path):
    table = load("smoothing").main(["--quick", "--out", str(tmp_path)])
    assert "batch smoother" in table and "online Kalman filter" in table
    assert (tmp_path / "smoothing.md").exists()


def test_sweep_on_a_dask_cluster_equals_the_local_run(tmp_path):
    """The route the README gives for sweeps beyond one machine, on a local process cluster."""
    distributed = pytest.importorskip("distributed")
    import joblib

    module = load("calibration")  # importable by name from the repository root, as on a cluster
    # one trial per case (the quick run's three are test_calibration's): the route, not the sweep
    local = module.main(["--trials", "1", "--n-jobs", "1", "--out", str(tmp_path / "local")])
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
        joblib.parallel_config(backend="dask"),
    ):
        client.run(sys.path.insert, 0, str(ROOT))  # the workers import experiments.calibration
        remote = module.main(["--trials", "1", "--n-jobs", "-1", "--out", str(tmp_path / "dask")])
    assert remote == local
    assert len(table_rows(remote)) == len(CASES) * len(module.METHODS)


def test_spike_quick(tmp_path):
    table = load("spike").main(["--quick", "--out", str(tmp_path)])
    rows = table_rows(table)
    assert [r[:2] for r in rows] == [
        [m, place] for m in estimator_names() for place in ("rest", "movement")
    ]
    for r in rows:
        assert first_number(r[3]) == 1.0  # every glitch flagged
        assert first_number(r[-1]) == 0.0  # and then exactly a dropped frame
    assert (tmp_path / "spike.md").exists()
    with pytest.raises(SystemExit):
        load("spike").main(["--sessions", "0", "--out", str(tmp_path)])


def test_soak_quick(tmp_path):
    module = load("soak")
    table = module.main(["--quick", "--out", str(tmp_path)])
    rows = table_rows(table)
    assert [r[:2] for r in rows] == [
        [stream, method] for stream in ("trials", "one session") for method in estimator_names()
    ]
    for r in rows:
        assert int(r[2]) == module.QUICK_SAMPLES and int(r[4]) == 0  # every belief finite
        assert float(r[5]) > -1e-9  # covariances PSD
    assert (tmp_path / "soak.md").exists()


def test_bench_kernel_quick_prints_every_target():
    text = load("bench_kernel").main(["--quick"])
    timings, rest = text.split("Memory a `record=True` filter keeps per sample")
    memory, scaling = rest.split("Grid update against the problem size")
    rows = table_rows(timings)
    assert "bank kernel: numba" in text
    targets = [r for r in rows if r[2].startswith("≤")]
    # the grid (default and onset-free) twice each, its downdate against numpy (kernel and
    # update), the mixture update with and without tempered components; per estimator 4
    # prediction targets, the robust-filter issue's 150-step robot mean and its next robot
    # command
    assert len(targets) == 12 + 6 * len(estimator_names())
    assert sum("numpy reference" in r[0] and "ratio" in r[0] for r in targets) == 2
    assert sum(r[0].startswith("mixture update") for r in targets) == 2
    assert sum("next robot command" in r[0] for r in targets) == len(estimator_names())
    assert all(r[2].endswith(("met", "missed")) for r in targets)
    assert all(float(r[1]) > 0 for r in rows)
    kib = {r[0]: float(r[1]) for r in table_rows(memory)}
    assert set(kib) == set(estimator_names())
    # a history row is [t, y, 5 numbers per task]: about 0.15 KiB, far below the 4 KiB budget
    assert all(0.0 < v < 4.0 for v in kib.values())
    assert [r[0] for r in table_rows(scaling)] == ["K", "K", "A", "A"]


def test_bench_serve_quick_loses_nothing_and_reports_the_latency_target():
    pytest.importorskip("pylsl")
    text = load("bench_serve").main(["--quick"])
    (row,) = table_rows(text)
    assert row[0] == DEFAULT_METHOD and int(row[1]) > 300
    assert int(row[3]) == 0 and int(row[1]) == int(row[2])  # every sample answered
    assert 0 < float(row[4]) <= float(row[5]) and row[7] in ("met", "missed")


def test_latent_onset(tmp_path):
    module = load("latent_onset")
    rows = table_rows(module.main(["--quick", "--out", str(tmp_path)]))
    assert len(rows) == 2 * len(module.VARIANTS) and (tmp_path / "latent_onset.md").exists()
    early = {row[1]: row for row in rows if row[0] == "0.2-3 s early"}
    # a clock started early: the latent onset keeps the truth within its stds far more often
    assert float(early["grid (default)"][3]) > float(early["grid, onset_step=0"][3])
    # and the mixture's reads the rest as rest: phase 0 within its stds, no speed warning
    assert float(early["mixture (default)"][6]) == 1.0 and early["mixture (default)"][7] == "0"


def test_task_confidence_reads_the_untempered_and_the_default_belief(toy_data):
    """The experiment's second belief is what the default filter returns, its first the
    untempered one; with ``task_time`` 0 they are one, and tempered (an even frame rate,
    an even prior) the same task is the most probable, less sure."""
    module = load("task_confidence")
    base = pf.TaskLibrary.fit(toy_data, obs_noise=MOCAP_NOISE)
    trial = toy_data["screw_handover"][1]
    for tau in (0.0, 0.05):
        library = pf.TaskLibrary(
            {n: replace(base[n], info={**base[n].info, "task_time": tau}) for n in base.names}
        )
        task, rows = module.stream((library, trial, "screw_handover", DEFAULT_METHOD))
        assert task == "screw_handover" and rows.shape == (trial.n_steps, 4)
        online = pf.OnlineFilter(library)
        default = [
            max(online.update(t, y).probabilities.values())
            for t, y in zip(trial.t, trial.human, strict=True)
        ]
        np.testing.assert_allclose(rows[:, 3], default, rtol=1e-9)
        np.testing.assert_array_equal(rows[:, 0], rows[:, 2])
        if tau == 0.0:
            np.testing.assert_allclose(rows[:, 1], rows[:, 3], rtol=1e-9)
        else:
            assert (rows[:, 3] <= rows[:, 1] + 1e-12).all() and (
                rows[:, 3] < rows[:, 1] - 0.01
            ).any()
    assert rows[-1, 0] == 1 and rows[:, 1].min() < 0.99  # not trivially certain throughout


def test_task_confidence_quick_keeps_the_most_probable_task(tmp_path):
    module = load("task_confidence")
    if not module.nuisi.DEFAULT_DATA.exists():
        pytest.skip(f"NuiSI data not at {module.nuisi.DEFAULT_DATA}")
    rows = table_rows(module.main(["--quick", "--out", str(tmp_path)]).split("\n\nThe default")[0])
    assert [r[1] for r in rows] == list(module.LABELS) and {r[0] for r in rows} == {"mixture"}
    assert rows[0][2:4] == rows[1][2:4]  # frames and share right: an even rate, same argmax
    assert (tmp_path / "task_confidence.md").exists()


def test_soak_live_quick_answers_every_sample(tmp_path):
    body = load("soak_live").main(["--quick", "--out", str(tmp_path)])
    row = table_rows(body)[0]
    assert row[0] == row[2] == "3000"  # every sample answered
    assert int(row[3]) >= 2 and row[4] == "0"


def test_nuisi_timing_quick_gives_every_forecast_for_both_sets(tmp_path):
    module = load("nuisi_timing")
    if not module.nuisi.DEFAULT_DATA.exists():
        pytest.skip(f"NuiSI data not at {module.nuisi.DEFAULT_DATA}")
    body = module.main(["--quick", "--out", str(tmp_path)])
    test, loo = (table_rows(part) for part in body.split("Leave-one-out")[:2])
    assert len(test) == len(loo) == 1 + 2 + 3  # as fitted, two noise times, three references
    assert all(first_number(c) > 0 for r in test + loo for c in r[1:])
    # the hindsight reference knows the rest: never worse than the estimator's phase now
    for rows in (test, loo):
        by = {r[0]: [first_number(c) for c in r[1:]] for r in rows}
        estimated = by["prior mean at the estimated phase now, nominal rate"]
        best = by["prior mean at the best phase now in hindsight, nominal rate"]
        assert all(b <= e + 1e-9 for b, e in zip(best, estimated, strict=True))
    assert (tmp_path / "nuisi_timing.md").exists()


def test_bench_update_quick_times_every_part_of_the_trial(tmp_path):
    module = load("bench_update")
    rows = table_rows(module.main(["--quick", "--out", str(tmp_path)]))
    assert [r[0] for r in rows] == list(module.PARTS)
    counts = [int(r[1]) for r in rows]
    assert counts[-1] == sum(counts[:-1]) > 0  # every update in exactly one part
    assert all(0 < first_number(r[2]) <= first_number(r[3]) <= first_number(r[4]) for r in rows)
    assert rows[-1][5] in ("met", "missed")
    assert not list(tmp_path.iterdir())  # a quick run never writes the committed table
