"""Old public names keep working for one release: each warns and gives what the new one gives.

Also: the per-task log evidence has one type, a dict by task name, on every result.
"""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf


@pytest.fixture(scope="module")
def trial(toy_data):
    return toy_data["hold_screwdriver"][0]


def test_phase_posterior_class_is_the_alpha_posterior_with_a_warning():
    with pytest.warns(DeprecationWarning, match="AlphaPosterior"):
        old = pf.PhasePosterior
    assert old is pf.AlphaPosterior
    from phasefilter.inference.grid import posterior

    with pytest.warns(DeprecationWarning, match="AlphaPosterior"):
        assert posterior.PhasePosterior is pf.AlphaPosterior
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        _ = pf.Nope


def test_the_old_function_and_method_names_warn_and_agree(library, trial):
    model = library["hold_screwdriver"]
    t, y = trial.t[:20], trial.human[:20]
    new = pf.alpha_posterior(model, t, y)
    with pytest.warns(DeprecationWarning, match="alpha_posterior"):
        old = pf.phase_posterior(model, t, y)
    np.testing.assert_array_equal(old.log_prob, new.log_prob)

    rec = library.recognize(t, y)
    with pytest.warns(DeprecationWarning, match="Recognition.phase_posterior"):
        old = rec.phase_posterior("hold_screwdriver")
    np.testing.assert_array_equal(old.log_prob, rec.alpha_posterior("hold_screwdriver").log_prob)

    online = pf.OnlineFilter(library, "grid")
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    with pytest.warns(DeprecationWarning, match="OnlineFilter.phase_posteriors"):
        old = online.phase_posteriors()
    for a, b in zip(old, online.alpha_posteriors(), strict=True):
        np.testing.assert_array_equal(a.log_prob, b.log_prob)


def test_the_old_plot_name_warns(library, trial):
    import matplotlib

    matplotlib.use("Agg")
    from phasefilter import plotting

    post = pf.alpha_posterior(library["hold_screwdriver"], trial.t[:10], trial.human[:10])
    with pytest.warns(DeprecationWarning, match="plot_alpha_posterior"):
        ax = plotting.plot_phase_posterior(post.alphas, post.prob)
    assert len(ax.lines) + len(ax.collections) > 0


def test_log_evidence_is_a_dict_by_task_on_every_result(library, trial):
    session = pf.Session(trial.t[:30], trial.human[:30])
    rec = library.recognize(session.t, session.y)
    run = pf.filter_session(library, session, method="grid", gate=0.0, onset_step=0.0)
    for result in (rec, run):
        assert isinstance(result.log_evidence, dict)
        assert list(result.log_evidence) == list(library.names)
        assert all(isinstance(v, float) and np.isfinite(v) for v in result.log_evidence.values())
    # the grid filter with its clock at the onset and no gate is the batch posterior
    for name in library.names:
        assert run.log_evidence[name] == pytest.approx(rec.log_evidence[name], abs=1e-6)


def test_load_result_is_smooth_result_load_with_a_warning(library, trial, tmp_path):
    pytest.importorskip("gtsam")
    session = pf.Session(trial.t[:30:2], trial.human[:30:2])
    result = pf.smooth(library, session)
    path = result.save(tmp_path / "r")
    from phasefilter.inference.smoother import load_result

    with pytest.warns(DeprecationWarning, match="SmoothResult.load"):
        old = load_result(path, library)
    new = pf.SmoothResult.load(path, library)
    assert old.log_evidence == new.log_evidence
    assert isinstance(new.log_evidence, dict)
