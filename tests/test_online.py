import tracemalloc

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.sim.synthetic import toy_trial
from tests.conftest import MOCAP_NOISE


def sparse_masked_trial(rng, name, n_obs=30, p_missing=0.25, fraction=1.0):
    trial = toy_trial(name, rng)
    last = max(int(fraction * trial.n_steps), n_obs)
    idx = np.sort(rng.choice(last, n_obs, replace=False))  # irregular times
    y = trial.human[idx] + rng.normal(0.0, MOCAP_NOISE, (n_obs, 3))
    y[rng.random(y.shape) < p_missing] = np.nan
    return trial, trial.t[idx], y


@pytest.mark.parametrize("rule", ["plugin", "marginal"])
def test_recursive_grid_equals_batch_after_every_sample(library, rule):
    rng = np.random.default_rng(17)
    trial, t, y = sparse_masked_trial(rng, "screw_handover", n_obs=25)
    y[5] = np.nan  # an all-NaN sample advances time only
    online = pf.OnlineFilter(library, "grid", n_alpha=25, rule=rule)
    tq = np.linspace(0.0, trial.duration, 40)
    for j in range(t.size):
        belief = online.update(t[j], y[j])
        batch = library.recognize(t[: j + 1], y[: j + 1], n_alpha=25, rule=rule)
        np.testing.assert_allclose(
            belief.log_probabilities, batch.log_probabilities, atol=1e-9, rtol=0
        )
        for ours, ref in zip(online.phase_posteriors(), batch.posteriors, strict=True):
            np.testing.assert_allclose(ours.log_prob, ref.log_prob, atol=1e-9, rtol=0)
            assert ours.map_alpha == ref.map_alpha
        for name in library.names:
            ours, ref = online.predict(tq, name), batch.predict(tq, name)
            np.testing.assert_allclose(ours.mean, ref.mean, atol=1e-9, rtol=0)
            np.testing.assert_allclose(ours.var, ref.var, atol=1e-9, rtol=0)
        assert belief.n_samples == j + 1 and belief.t == t[j]
    avg_ours = online.predict(tq, average=True, min_weight=0.0)
    avg_ref = batch.predict(tq, average=True, min_weight=0.0)
    np.testing.assert_allclose(avg_ours.mean, avg_ref.mean, atol=1e-9, rtol=0)
    np.testing.assert_allclose(avg_ours.var, avg_ref.var, atol=1e-9, rtol=0)
    np.testing.assert_allclose(
        online.predict_robot_mean(tq), online.predict(tq).robot.mean, atol=1e-12
    )


def test_robot_block_recovered_exactly(library):
    model = library["hold_screwdriver"]
    t, y = (
        np.array([0.2, 0.9, 1.4]),
        np.array([[0.9, -0.2, 0.9], [np.nan, -0.1, 0.95], [0.8, 0.0, 1.0]]),
    )
    full = model.condition(t, y, 1.1)
    n_h = model.n_human * model.n_basis
    recovered = model.from_human_posterior(full.mean[:n_h], full.cov[:n_h, :n_h], 1.1)
    np.testing.assert_allclose(recovered.mean, full.mean, atol=1e-10)
    np.testing.assert_allclose(recovered.cov, full.cov, atol=1e-10)


def test_no_sample_gives_the_prior(library):
    for method in ("grid", "kalman"):
        belief = pf.OnlineFilter(library, method).belief
        np.testing.assert_allclose(list(belief.probabilities.values()), 1 / 3)
        assert belief.n_samples == 0


def test_record_history_and_reset(library):
    rng = np.random.default_rng(4)
    _, t, y = sparse_masked_trial(rng, "plate_handover", n_obs=12)
    for method in ("grid", "kalman"):
        online = pf.OnlineFilter(library, method, record=True)
        beliefs = [online.update(tj, yj) for tj, yj in zip(t, y, strict=True)]
        hist = online.history()
        np.testing.assert_array_equal(hist.t, t)
        np.testing.assert_array_equal(hist.y, y)
        assert hist.probabilities.shape == (12, 3)
        np.testing.assert_allclose(hist.probabilities.sum(axis=1), 1.0)
        np.testing.assert_allclose(hist.probabilities[-1], list(beliefs[-1].probabilities.values()))
        assert hist.phase[-1, 0] == beliefs[-1].phase["plate_handover"].value
        online.reset()
        assert online.history().t.size == 0 and online.belief.n_samples == 0
    with pytest.raises(ValueError, match="record=True"):
        pf.OnlineFilter(library).history()


def _state_arrays(online):
    state = online._state
    return state.mean.copy(), state.cov.copy(), state.loglik.copy()


@pytest.mark.parametrize("method", ["grid", "kalman"])
def test_bad_samples_are_rejected_and_leave_state_unchanged(library, method):
    online = pf.OnlineFilter(library, method)
    online.update(0.5, [0.9, -0.25, 0.86])
    before, belief = _state_arrays(online), online.belief
    bad = [
        ((0.4, [0.9, -0.2, 0.9]), ValueError, r"t >= 0.5 .*time must not go backwards"),
        ((0.6, [0.9, -0.2]), ValueError, r"y with shape \(3,\)"),
        ((0.6, [0.9, np.inf, 0.9]), ValueError, "without infinite values"),
        ((np.nan, [0.9, -0.2, 0.9]), ValueError, "t finite"),
        ((-1.0, [0.9, -0.2, 0.9]), ValueError, "t >= 0"),
        (("0.6", [0.9, -0.2, 0.9]), TypeError, "t as a real number"),
    ]
    for args, error, match in bad:
        with pytest.raises(error, match=match):
            online.update(*args)
        for a, b in zip(before, _state_arrays(online), strict=True):
            np.testing.assert_array_equal(a, b)
        assert online.belief is belief
    with pytest.raises(ValueError, match="Unknown task 'nope'"):
        online.predict([0.0, 1.0], task="nope")
    with pytest.raises(ValueError, match="method to be one of"):
        pf.OnlineFilter(library, "particle")
    with pytest.raises(TypeError, match="library as a TaskLibrary"):
        pf.OnlineFilter({"a": library["plate_handover"]})


@pytest.mark.parametrize("method", ["grid", "kalman"])
def test_long_run_stays_symmetric_psd_and_memory_flat(library, method):
    models = {name: library[name] for name in library.names}
    small = pf.TaskLibrary(models)
    online = pf.OnlineFilter(small, method, n_alpha=5)
    rng = np.random.default_rng(0)
    trial = toy_trial("plate_handover", rng)
    n_total = 10_000
    samples = trial.human[np.minimum(np.arange(n_total), trial.n_steps - 1)]
    samples = samples + rng.normal(0.0, MOCAP_NOISE, samples.shape)
    for j in range(n_total - 1000):
        online.update(j * 0.02, samples[j])
    tracemalloc.start()  # what stays allocated must not grow from sample 9500 to 10000
    for j in range(n_total - 1000, n_total):
        online.update(j * 0.02, samples[j])
        if j == n_total - 501:
            held = tracemalloc.get_traced_memory()[0]
    grown = tracemalloc.get_traced_memory()[0] - held
    tracemalloc.stop()
    assert grown < 10_000, grown
    cov = online._state.cov
    np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
    eig = np.linalg.eigvalsh(cov)
    assert (eig.min(axis=1) > -1e-9 * eig.max(axis=1)).all()
    assert np.isfinite(list(online.belief.probabilities.values())).all()
    assert online.belief.task == "plate_handover"


def test_grid_weight_posterior_equals_batch_conditioning_at_map_alpha(library):
    rng = np.random.default_rng(23)
    _, t, y = sparse_masked_trial(rng, "hold_screwdriver", n_obs=15)
    online = pf.OnlineFilter(library, "grid")
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    batch = library.recognize(t, y)
    for name in library.names:
        ours = online.weight_posterior(name)
        model = library[name]
        exact = model.condition(t, y, batch.alpha[name])
        assert ours.alpha == batch.alpha[name]
        np.testing.assert_allclose(ours.mean, exact.mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.cov, exact.cov, atol=1e-9, rtol=0)


def test_tasks_with_different_bases_are_rejected(toy_data):
    library = pf.TaskLibrary(
        {
            "a": pf.InteractionProMP.fit(toy_data["plate_handover"], n_basis=10),
            "b": pf.InteractionProMP.fit(toy_data["screw_handover"], n_basis=20),
        }
    )
    with pytest.raises(ValueError, match="same basis"):
        pf.OnlineFilter(library, "grid")
    with pytest.raises(ValueError, match="same basis"):
        pf.OnlineFilter(library, "kalman")


def test_history_becomes_a_saved_session(library, tmp_path):
    rng = np.random.default_rng(8)
    _, t, y = sparse_masked_trial(rng, "plate_handover", n_obs=10)
    online = pf.OnlineFilter(library, "kalman", record=True)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    session = online.history().to_session(subject="sim")
    path = session.save(tmp_path / "session")
    loaded = pf.Session.load(path)
    np.testing.assert_array_equal(loaded.t, t)
    np.testing.assert_array_equal(loaded.y, y)  # NaN preserved
    assert loaded.metadata == {"filter": "kalman", "subject": "sim"}
    replay = pf.OnlineFilter(library, "kalman")
    for tj, yj in zip(loaded.t, loaded.y, strict=True):
        belief = replay.update(tj, yj)
    assert belief.probabilities == online.belief.probabilities
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match="truncated"):
        pf.Session.load(tmp_path / "cut.npz")
    with pytest.raises(ValueError, match="non-decreasing"):
        pf.Session([0.0, 1.0, 0.5], np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"y with shape \(2, n_human\)"):
        pf.Session([0.0, 1.0], np.zeros((3, 3)))
