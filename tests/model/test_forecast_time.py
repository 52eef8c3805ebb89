"""The timing evidence's correlation time checked by held-out forecasts (forecast_time.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.training import forecast_time
from phasefilter.training.forecast_time import CANDIDATES, FRACTIONS, choose
from tests.model.test_task_time import two_tasks


def test_the_tasks_own_times_stay_unless_a_library_wide_one_is_clearly_better():
    assert choose(np.array([1.0, 0.995, 1.2])) == 0  # within the tolerance
    assert choose(np.array([1.0, 0.98, 0.9])) == 2
    assert choose(np.array([0.5, 0.6, 0.7])) == 0


def test_a_forecast_checked_library_records_its_checks_and_keeps_them_in_files(tmp_path):
    demos = two_tasks(0.2)
    own = pf.TaskLibrary.fit(demos, n_basis=5, obs_noise=0.05)
    library = pf.TaskLibrary.fit(demos, n_basis=5, obs_noise=0.05, noise_time="forecast")
    info = library["a"].info
    errors = info["heldout_forecast_error"]
    assert list(errors) == ["own", *(f"{tau:g}" for tau in CANDIDATES)]
    assert all(np.isfinite(e) and e > 0 for e in errors.values())
    kept = choose(np.array(list(errors.values())))
    if kept == 0:
        assert info["forecast_time"] is None
        assert [library[n].noise_time for n in library.names] == [
            own[n].noise_time for n in own.names
        ]
    else:
        assert info["forecast_time"] == CANDIDATES[kept - 1]
        assert {library[n].noise_time for n in library.names} == {CANDIDATES[kept - 1]}
    assert info["phase_std_scale"]["mixture"] >= 1.0
    loaded = pf.TaskLibrary.load(library.save(tmp_path / "lib"))
    assert loaded["b"].info["phase_std_scale"] == info["phase_std_scale"]
    assert loaded["b"].info["heldout_forecast_error"] == errors


def test_the_checks_are_every_fold_and_fraction(monkeypatch):
    seen = []
    original = forecast_time._forecast_checks

    def spy(library, task, demo, scale, make_filter):
        out = original(library, task, demo, scale, make_filter)
        seen.append((task, len(out)))
        return out

    monkeypatch.setattr(forecast_time, "_forecast_checks", spy)
    pf.TaskLibrary.fit(two_tasks(0.2), n_basis=5, obs_noise=0.05, noise_time="forecast")
    # 2 tasks x 6 held-out demonstrations x (the tasks' own + every candidate)
    assert len(seen) == 2 * 6 * (1 + len(CANDIDATES))
    assert {n for _, n in seen} == {len(FRACTIONS)}


def test_the_std_scale_widens_the_reported_phase_and_alpha_of_its_estimator_only(library):
    wide = pf.TaskLibrary(
        {
            n: dataclasses.replace(
                library[n], info={**library[n].info, "phase_std_scale": {"mixture": 2.0}}
            )
            for n in library.names
        }
    )
    trial = pf.sim.toy_trial("plate_handover", np.random.default_rng(3))
    for method, factor in (("mixture", 2.0), ("grid", 1.0)):
        plain, widened = pf.OnlineFilter(library, method), pf.OnlineFilter(wide, method)
        for t, y in zip(trial.t[:60:3], trial.human[:60:3], strict=True):
            a, b = plain.update(t, y), widened.update(t, y)
        for task in library.names:
            assert b.phase(task=task).value == a.phase(task=task).value
            assert b.phase(task=task).std == pytest.approx(factor * a.phase(task=task).std)
            assert b.alpha[task].std == pytest.approx(factor * a.alpha[task].std)
            assert b.alpha[task].value == a.alpha[task].value
        # the timing belief itself and the forecast are the estimator's own
        query = np.linspace(0.0, 2.0, 30)
        np.testing.assert_array_equal(
            widened.predict(query).robot.mean, plain.predict(query).robot.mean
        )


def test_one_model_cannot_check_its_forecast_alone():
    with pytest.raises(ValueError, match="TaskLibrary.fit"):
        pf.InteractionProMP.fit(two_tasks(0.2)["a"], n_basis=5, noise_time="forecast")


def test_a_misspelt_noise_time_names_the_library_choices():
    with pytest.raises(ValueError, match="'auto', 'forecast' or a float"):
        pf.TaskLibrary.fit(two_tasks(0.2), n_basis=5, noise_time="forecst")
