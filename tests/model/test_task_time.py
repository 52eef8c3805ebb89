"""The task evidence's correlation time, chosen on held-out recognition (task_time.py)."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.model.correlation import TIME_GRID, task_time_of


def two_tasks(shift: float, seed: int = 8) -> dict:
    """Two tasks of the same smooth family (P = 2, Q = 2), the second ``shift`` higher."""
    rng = np.random.default_rng(seed)
    demos = {"a": [], "b": []}
    for _ in range(6):
        duration = rng.uniform(0.8, 1.6)
        t = np.linspace(0.0, duration, 40)
        z = t / duration
        for shift_k, name in ((0.0, "a"), (shift, "b")):
            coef = rng.normal(scale=0.3, size=(4, 3))
            dofs = np.stack([shift_k + c[0] + c[1] * z + np.sin(3 * z) for c in coef], axis=1)
            demos[name].append(pf.Demonstration(t, dofs[:, :2], dofs[:, 2:]))
    return demos


@pytest.mark.parametrize("shift", [0.2, 5.0])
def test_the_held_out_recognition_chooses_how_far_to_temper(shift):
    """Tasks 16 prior stds apart are right and sure when held out: nothing to temper. Tasks
    under one std apart are often wrong when held out: tempering scores better there."""
    library = pf.TaskLibrary.fit(two_tasks(shift), n_basis=5, obs_noise=0.05)
    info = library["a"].info
    score = np.array(info["heldout_task_score"])
    assert info["heldout_task_checks"] == 2 * 5 * 4  # 5 folds a task, 4 fractions each
    assert info["task_time"] == TIME_GRID[int(np.argmax(score))]
    assert {library[n].info["task_time"] for n in library.names} == {info["task_time"]}
    assert task_time_of(tuple(library[n] for n in library.names)) == info["task_time"]
    if shift > 1.0:
        assert info["task_time"] == 0.0 and score[0] > -1e-3
    else:
        assert info["task_time"] > 0.0 and score.max() > score[0] + 1.0


def test_the_task_time_is_kept_in_files_and_left_out_of_single_models(tmp_path):
    library = pf.TaskLibrary.fit(two_tasks(0.2), n_basis=5, obs_noise=0.05)
    loaded = pf.TaskLibrary.load(library.save(tmp_path / "lib"))
    assert loaded["b"].info["task_time"] == library["b"].info["task_time"] > 0.0
    alone = pf.InteractionProMP.fit(two_tasks(0.2)["a"], n_basis=5, obs_noise=0.05)
    assert "task_time" not in alone.info
    # a model from elsewhere carries no task time: nothing is tempered
    assert task_time_of((alone, library["b"])) == 0.0
    single = pf.TaskLibrary.fit({"a": two_tasks(0.2)["a"]}, n_basis=5, obs_noise=0.05)
    assert "task_time" not in single["a"].info  # one task: nothing to compare
