"""The default observation noise is safe: clean demos, noisy observations, no argument."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import phasefilter as pf
from phasefilter.model import noise


def _holdout_accuracy(data, noise_std, fraction=0.25, **fit_kwargs):
    """Every third demonstration of each task held out, recognised from its first part.

    The recognition does not depend on ``noise_time`` (tests/model/test_correlation.py), so
    the refits skip its leave-one-out choice.
    """
    rng = np.random.default_rng(42)
    hits = n = 0
    for name, demos in data.items():
        for i in range(0, len(demos), 3):
            fold = dict(data)
            fold[name] = demos[:i] + demos[i + 1 :]
            library = pf.TaskLibrary.fit(fold, noise_time=0.0, **fit_kwargs)
            demo = demos[i]
            idx = np.arange(0, max(int(fraction * demo.n_steps), 1), 2)
            y = demo.human[idx] + rng.normal(0.0, noise_std, (idx.size, demo.n_human))
            hits += library.recognize(demo.t[idx], y).task == name
            n += 1
    return hits / n


@pytest.mark.slow
def test_default_noise_recognises_noisy_observations_like_the_tuned_one(toy_data):
    """Clean synthetic demos, 5 mm observation noise, 25 % observed (the issue's case)."""
    tuned = _holdout_accuracy(toy_data, 0.005, obs_noise=0.005)
    default = _holdout_accuracy(toy_data, 0.005)
    residual_only = _holdout_accuracy(toy_data, 0.005, obs_noise=0.0)
    print(f"tuned {tuned:.3f} default {default:.3f} residual only {residual_only:.3f}")
    assert default >= tuned - 0.05
    assert residual_only < default  # the old default: the case the new one must fix


def test_library_shares_one_sensor_noise_above_the_floor(toy_data):
    library = pf.TaskLibrary.fit(toy_data)
    stds = np.array([m.info["sensor_std"] for m in library.values()])
    assert np.allclose(stds, stds[0])
    for name, model in library.items():
        spread = noise.human_spread([d.human for d in toy_data[name]])
        own = pf.InteractionProMP.fit(toy_data[name])
        assert own.info["noise_scale"] >= noise.NOISE_FLOOR
        np.testing.assert_allclose(own.info["sensor_std"], own.info["noise_scale"] * spread)
        assert (stds[0] >= np.array(own.info["sensor_std"]) - 1e-15).all()
        np.testing.assert_allclose(
            model.noise_var[: model.n_human],
            own.noise_var[: own.n_human] - np.square(own.info["sensor_std"]) + stds[0] ** 2,
        )


def test_heldout_evidence_equals_scipy(small_model):
    """One fold of the held-out evidence against the dense Gaussian of its samples."""
    rng = np.random.default_rng(0)
    model = small_model
    n_h = model.n_human * model.n_basis
    humans = [rng.normal(size=(12, model.n_human)) for _ in range(2)]
    phases = [np.linspace(0, 1, 12)] * 2
    resid = np.array([1e-3, 2e-3])
    spread = np.array([0.5, 0.5])
    scales = np.array([0.1, 0.4])

    def fit_human(keep):
        return model.mean[:n_h], model.cov[:n_h, :n_h], resid

    _, evidence = noise.heldout_noise_scale(
        humans, phases, fit_human, model.basis, spread, n_eval=12, scales=scales
    )
    psi = model.basis(phases[0])
    # rows ordered (sample, DoF): H[(j, d)] = psi_j in block d
    H = np.zeros((12 * model.n_human, n_h))
    for j in range(12):
        for d in range(model.n_human):
            H[j * model.n_human + d, d * model.n_basis : (d + 1) * model.n_basis] = psi[j]
    for s, c in enumerate(scales):
        R = np.tile(resid + (c * spread) ** 2, 12)
        S = H @ model.cov[:n_h, :n_h] @ H.T + np.diag(R)
        want = sum(
            stats.multivariate_normal(H @ model.mean[:n_h], S).logpdf(h.reshape(-1)) for h in humans
        )
        const = 12 * model.n_human * np.log(2 * np.pi)  # the evidence drops 2 pi terms
        assert evidence[s] == pytest.approx(want + const, abs=1e-8)


def test_with_sensor_noise_replaces_the_sensor_part(toy_data):
    demos = toy_data["plate_handover"]
    a = pf.InteractionProMP.fit(demos, obs_noise=0.01).with_sensor_noise(0.0)
    b = pf.InteractionProMP.fit(demos, obs_noise=0.0)
    np.testing.assert_allclose(a.noise_var, b.noise_var, rtol=1e-9)
    with pytest.raises(ValueError, match="sensor_std finite and >= 0"):
        b.with_sensor_noise(-1.0)


def test_sensor_noise_per_call_equals_a_library_with_that_noise(library, toy_data):
    """recognize(obs_noise=) and OnlineFilter(obs_noise=) use the library re-noised."""
    demo = toy_data["plate_handover"][0]
    idx = np.arange(0, 40, 3)
    t, y = demo.t[idx], demo.human[idx]
    renoised = library.with_sensor_noise(0.02)
    for model in renoised.values():
        np.testing.assert_allclose(model.info["sensor_std"], 0.02)
    a = library.recognize(t, y, obs_noise=0.02)
    b = renoised.recognize(t, y)
    np.testing.assert_allclose(a.log_probabilities, b.log_probabilities)
    assert not np.allclose(a.log_probabilities, library.recognize(t, y).log_probabilities)
    online = pf.OnlineFilter(library, "grid", obs_noise=0.02, onset_step=0.0)  # batch clock
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
    np.testing.assert_allclose(
        [belief.probabilities[n] for n in library.names], np.exp(b.log_probabilities), atol=1e-9
    )


def test_load_accepts_what_save_was_given(library, tmp_path):
    written = library.save(tmp_path / "mylib")
    assert written.name == "mylib.npz"
    again = pf.TaskLibrary.load(tmp_path / "mylib")
    assert again.names == library.names
    with pytest.raises(FileNotFoundError):
        pf.TaskLibrary.load(tmp_path / "other")
