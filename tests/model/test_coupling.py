"""The human-robot coupling of the weight covariance, chosen on held-out forecasts (coupling.py)."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.training import coupling
from phasefilter.training.coupling import COUPLINGS, choose, coupled_cov, with_coupling


def handovers(related: bool, n: int = 7, seed: int = 5) -> list[pf.Demonstration]:
    """One human and one robot DoF; the robot follows the human (``related``) or not."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n):
        duration = rng.uniform(0.8, 1.4)
        t = np.linspace(0.0, duration, 50)
        z = t / duration
        c = rng.normal(scale=0.4, size=2)
        human = c[0] + c[1] * z + np.sin(3 * z)
        if related:
            robot = 0.5 + 2.0 * human + rng.normal(scale=0.01, size=z.size)
        else:
            d = rng.normal(scale=0.4, size=2)
            robot = d[0] + d[1] * z + np.cos(2 * z)
        demos.append(pf.Demonstration(t, human[:, None], robot[:, None]))
    return demos


FIT = {"n_basis": 5, "obs_noise": 0.02, "noise_time": 0.0}


def test_the_full_coupling_stays_unless_another_is_clearly_better():
    assert choose(np.array([1.2, 1.0, 0.995])) == 2  # within the tolerance
    assert choose(np.array([0.9, 0.95, 1.0])) == 0
    assert choose(np.array([0.5, 0.6, 0.4])) == 2


def test_the_coupled_covariance_scales_the_cross_blocks_only_and_stays_positive_definite():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(9, 12))
    cov = a.T @ a / 9 + 1e-3 * np.eye(12)
    for g in (0.0, 0.3, 1.0):
        out = coupled_cov(cov, 4, g)
        np.testing.assert_array_equal(out[:4, :4], cov[:4, :4])
        np.testing.assert_array_equal(out[4:, 4:], cov[4:, 4:])
        np.testing.assert_allclose(out[4:, :4], g * cov[4:, :4], rtol=0, atol=0)
        assert np.linalg.eigvalsh(out).min() > 0
    np.testing.assert_array_equal(coupled_cov(cov, 4, 1.0), cov)


def test_conditioning_at_a_coupling_interpolates_the_prior_and_the_full_forecast():
    """The batch conditioning's robot mean is (1 - g) prior + g full, its weight covariance
    Sigma_RR - g^2 (Sigma_RR - full posterior's), and the human block is untouched."""
    model = pf.InteractionProMP.fit(handovers(True), coupling=1.0, **FIT)
    demo = handovers(True, n=1, seed=99)[0]
    t, y = demo.t[:20], demo.human[:20]
    n_h = model.n_human * model.n_basis
    posts = {g: with_coupling(model, g).condition(t, y) for g in (0.0, 0.4, 1.0)}
    mean = {g: p.mean for g, p in posts.items()}
    np.testing.assert_allclose(mean[0.4], 0.6 * mean[0.0] + 0.4 * mean[1.0], atol=1e-9)
    np.testing.assert_allclose(mean[0.0][n_h:], model.mean[n_h:], atol=1e-12)
    drop = posts[0.0].cov[n_h:, n_h:] - posts[1.0].cov[n_h:, n_h:]
    np.testing.assert_allclose(
        posts[0.4].cov[n_h:, n_h:], posts[0.0].cov[n_h:, n_h:] - 0.16 * drop, atol=1e-9
    )
    for g in (0.0, 0.4):
        np.testing.assert_allclose(posts[g].mean[:n_h], posts[1.0].mean[:n_h], atol=1e-12)
        np.testing.assert_allclose(posts[g].cov[:n_h, :n_h], posts[1.0].cov[:n_h, :n_h], atol=1e-12)


def test_the_online_default_forecast_is_linear_in_the_coupling_and_its_timing_does_not_move():
    """What heldout_coupling's algebra rests on, for the estimator it runs."""
    model = pf.InteractionProMP.fit(handovers(False), coupling=1.0, **FIT)
    demo = handovers(False, n=1, seed=99)[0]
    filters = {
        g: pf.OnlineFilter(pf.TaskLibrary({"task": with_coupling(model, g)}))
        for g in (0.0, 0.5, 1.0)
    }
    for j in range(0, 30, 2):
        beliefs = {g: f.update(demo.t[j], demo.human[j]) for g, f in filters.items()}
    query = demo.t[30:]
    f = {g: online.predict_robot_mean(query) for g, online in filters.items()}
    np.testing.assert_allclose(f[0.5], 0.5 * (f[0.0] + f[1.0]), atol=1e-9)
    assert np.abs(f[1.0] - f[0.0]).max() > 1e-3  # the coupling does move the forecast
    for g in (0.0, 0.5):
        assert beliefs[g].phase().value == beliefs[1.0].phase().value
        assert beliefs[g].phase().std == beliefs[1.0].phase().std


@pytest.mark.parametrize("related", [True, False])
def test_the_held_out_forecast_chooses_the_coupling(related):
    """A robot that follows the human keeps the full coupling; a robot that does not gets a
    weaker one, and on new demonstrations its forecast is better than the full coupling's."""
    model = pf.InteractionProMP.fit(handovers(related), coupling="auto", **FIT)
    info = model.info
    error = np.array(info["heldout_coupling_error"])
    assert info["heldout_couplings"] == list(COUPLINGS)
    assert info["heldout_coupling_checks"] == 7 * len(coupling.FRACTIONS)
    assert info["coupling"] == COUPLINGS[choose(error)]
    if related:
        assert info["coupling"] == 1.0 and error[-1] < 0.5 * error[0]
        return
    assert info["coupling"] < 1.0
    full = pf.InteractionProMP.fit(handovers(related), coupling=1.0, **FIT)
    chosen_err, full_err = [], []
    for demo in handovers(False, n=30, seed=77):
        for m, errs in ((model, chosen_err), (full, full_err)):
            online = pf.OnlineFilter(pf.TaskLibrary({"task": m}))
            for j in range(0, 25, 2):
                online.update(demo.t[j], demo.human[j])
            forecast = online.predict_robot_mean(demo.t[25:])
            errs.append(np.mean((forecast - demo.robot[25:]) ** 2))
    assert np.mean(chosen_err) < 0.95 * np.mean(full_err)


def test_a_given_coupling_is_used_and_checked():
    demos = handovers(False)
    full = pf.InteractionProMP.fit(demos, coupling=1.0, **FIT)
    half = pf.InteractionProMP.fit(demos, coupling=0.5, **FIT)
    n_h = full.n_human * full.n_basis
    np.testing.assert_array_equal(half.cov, coupled_cov(full.cov, n_h, 0.5))
    assert half.info["coupling"] == 0.5 and "heldout_coupling_error" not in half.info
    for bad in (1.5, -0.1, "strong"):
        with pytest.raises(ValueError, match="coupling"):
            pf.InteractionProMP.fit(demos, coupling=bad, **FIT)
    assert full.info["coupling"] == pf.InteractionProMP.fit(demos, **FIT).info["coupling"] == 1.0
    few = pf.InteractionProMP.fit(demos[:2], coupling="auto", **FIT)
    assert few.info["coupling"] == 1.0 and few.info["heldout_coupling_checks"] == 0


def test_the_choice_survives_save_and_load(tmp_path):
    demos = {"a": handovers(False), "b": handovers(True, seed=6)}
    library = pf.TaskLibrary.fit(demos, coupling="auto", **FIT)
    assert library["a"].info["coupling"] < 1.0 == library["b"].info["coupling"]
    loaded = pf.TaskLibrary.load(library.save(tmp_path / "lib"))
    for name in library.names:
        assert loaded[name].info["coupling"] == library[name].info["coupling"]
        np.testing.assert_array_equal(loaded[name].cov, library[name].cov)
