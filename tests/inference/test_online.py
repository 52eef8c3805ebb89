import tracemalloc
import warnings
from dataclasses import replace

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import estimator_names
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial


def sparse_masked_trial(rng, name, n_obs=30, p_missing=0.25, fraction=1.0):
    trial = toy_trial(name, rng)
    last = max(int(fraction * trial.n_steps), n_obs)
    idx = np.sort(rng.choice(last, n_obs, replace=False))  # irregular times
    y = trial.human[idx] + rng.normal(0.0, MOCAP_NOISE, (n_obs, 3))
    y[rng.random(y.shape) < p_missing] = np.nan
    return trial, trial.t[idx], y


@pytest.mark.parametrize(
    ("rule", "reach", "tau"),
    [("plugin", 1.0, 0.0), ("marginal", 1.0, 0.0), ("plugin", 2.0, 0.0), ("marginal", 1.0, 0.3)],
)
def test_recursive_grid_equals_batch_after_every_sample(library, rule, reach, tau):
    """``tau``: every model's residual correlation time (tempered timing evidence)."""
    library = pf.TaskLibrary({n: replace(library[n], noise_time=tau) for n in library.names})
    rng = np.random.default_rng(17)
    trial, t, y = sparse_masked_trial(rng, "screw_handover", n_obs=25)
    y[5] = np.nan  # an all-NaN sample advances time only
    opts = {"n_alpha": 25, "rule": rule, "reach": reach}
    # the batch functions take the clock at the onset: so does this grid
    online = pf.OnlineFilter(library, "grid", onset_step=0.0, **opts)
    session = pf.filter_session(library, pf.Session(t, y), "grid", onset_step=0.0, **opts)
    n_points = {post.alphas.size for post in online.alpha_posteriors()}
    assert n_points == ({25} if reach == 1.0 else n_points - {25}) and len(n_points) == 1
    tq = np.linspace(0.0, trial.duration, 40)
    for j in range(t.size):
        belief = online.update(t[j], y[j])
        batch = library.recognize(t[: j + 1], y[: j + 1], **opts)
        np.testing.assert_allclose(
            belief.log_probabilities, batch.log_probabilities, atol=1e-9, rtol=0
        )
        for ours, ref in zip(online.alpha_posteriors(), batch.posteriors, strict=True):
            np.testing.assert_allclose(ours.log_prob, ref.log_prob, atol=1e-9, rtol=0)
            assert ours.map_alpha == ref.map_alpha
        np.testing.assert_allclose(
            session.log_probabilities[j], batch.log_probabilities, atol=1e-9, rtol=0
        )
        for name in library.names:
            ours = online.predict(tq, name, average=False)
            ref = batch.predict(tq, name, average=False)
            np.testing.assert_allclose(ours.mean, ref.mean, atol=1e-9, rtol=0)
            np.testing.assert_allclose(ours.var, ref.var, atol=1e-9, rtol=0)
        assert belief.n_samples == j + 1 and belief.t == t[j]
    avg_ours = online.predict(tq, min_weight=0.0)
    avg_ref = batch.predict(tq, average=True, min_weight=0.0)
    np.testing.assert_allclose(avg_ours.mean, avg_ref.mean, atol=1e-9, rtol=0)
    np.testing.assert_allclose(avg_ours.var, avg_ref.var, atol=1e-9, rtol=0)
    for average in (False, True):
        np.testing.assert_allclose(
            online.predict_robot_mean(tq, average=average),
            online.predict(tq, average=average, min_weight=0.0).robot.mean,
            atol=1e-12,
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


@pytest.mark.parametrize("method", estimator_names())
def test_no_sample_gives_the_prior(library, method):
    belief = pf.OnlineFilter(library, method).belief
    np.testing.assert_allclose(list(belief.probabilities.values()), 1 / 3)
    assert belief.n_samples == 0
    for name in library.names:
        mean, std = _heavy_tailed_prior_moments(library[name], method)
        assert belief.alpha[name].value == pytest.approx(mean, rel=0.02)
        assert belief.alpha[name].std == pytest.approx(std, rel=0.1)


def _heavy_tailed_prior_moments(model, method):
    """Mean and std of the grid's alpha prior: the normal, or with the Kalman filter's
    log-normal rate prior the same to 2 %, mixed with eps = 1/(M+1) of a log-uniform out to
    ``DEFAULT_REACH`` times the slowest / fastest demo (``alpha_grid``'s tails, if any)."""
    from phasefilter.inference.grid.posterior import DEFAULT_REACH

    mu, sigma = model.alpha_mean, model.alpha_std
    if method == "kalman" or DEFAULT_REACH == 1.0:
        return mu, sigma
    demo = model.duration / np.asarray(model.info["durations"])
    lo, hi = max(demo.min() / DEFAULT_REACH, 0.05 * mu), DEFAULT_REACH * demo.max()
    eps = 1.0 / (demo.size + 1.0)
    log_span = np.log(hi / lo)
    first = (1 - eps) * mu + eps * (hi - lo) / log_span
    second = (1 - eps) * (sigma**2 + mu**2) + eps * (hi**2 - lo**2) / (2 * log_span)
    return first, np.sqrt(second - first**2)


@pytest.mark.parametrize("method", estimator_names())
def test_record_history_and_reset(library, method):
    rng = np.random.default_rng(4)
    _, t, y = sparse_masked_trial(rng, "plate_handover", n_obs=12)
    if True:
        online = pf.OnlineFilter(library, method, record=True)
        beliefs = [online.update(tj, yj) for tj, yj in zip(t, y, strict=True)]
        hist = online.history()
        np.testing.assert_array_equal(hist.t, t)
        np.testing.assert_array_equal(hist.y, y)
        assert hist.probabilities.shape == (12, 3)
        np.testing.assert_allclose(hist.probabilities.sum(axis=1), 1.0)
        np.testing.assert_allclose(hist.probabilities[-1], list(beliefs[-1].probabilities.values()))
        assert hist.phase[-1, 0] == beliefs[-1].phase(task="plate_handover").value
        online.reset()
        assert online.history().t.size == 0 and online.belief.n_samples == 0
    with pytest.raises(ValueError, match="record=True"):
        pf.OnlineFilter(library).history()


def _state_arrays(online):
    import dataclasses

    state = online.state
    return [
        np.array(getattr(state, f.name), copy=True)
        for f in dataclasses.fields(state)
        if isinstance(getattr(state, f.name), np.ndarray)
    ]


@pytest.mark.parametrize("method", estimator_names())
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
    with pytest.raises(TypeError, match=r"estimator takes the options .*got \['bogus'\]"):
        pf.OnlineFilter(library, method, bogus=1)


@pytest.mark.slow  # 10 000 updates per estimator: a small soak
@pytest.mark.parametrize("method", estimator_names())
def test_long_run_stays_symmetric_psd_and_memory_flat(library, method):
    models = {name: library[name] for name in library.names}
    small = pf.TaskLibrary(models)
    online = pf.OnlineFilter(small, method, **({"n_alpha": 5} if method != "kalman" else {}))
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
    cov = online.state.cov
    np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
    eig = np.linalg.eigvalsh(cov)
    assert (eig.min(axis=1) > -1e-9 * eig.max(axis=1)).all()
    assert np.isfinite(list(online.belief.probabilities.values())).all()
    assert online.belief.task == "plate_handover"


def test_grid_weight_posterior_equals_batch_conditioning_at_map_alpha(library):
    rng = np.random.default_rng(23)
    _, t, y = sparse_masked_trial(rng, "hold_screwdriver", n_obs=15)
    online = pf.OnlineFilter(library, "grid", onset_step=0.0)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    batch = library.recognize(t, y)
    for name in library.names:
        ours = online.weight_posterior(name, average=False)
        model = library[name]
        exact = model.condition(t, y, batch.map_alpha[name])
        assert ours.alpha == pytest.approx(batch.map_alpha[name], rel=1e-12)
        np.testing.assert_allclose(ours.mean, exact.mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.cov, exact.cov, atol=1e-9, rtol=0)


def test_tasks_with_different_bases_are_rejected(toy_data):
    library = pf.TaskLibrary(
        {
            "a": pf.InteractionProMP.fit(toy_data["plate_handover"], n_basis=10),
            "b": pf.InteractionProMP.fit(toy_data["screw_handover"], n_basis=20),
        }
    )
    for method in estimator_names():
        with pytest.raises(ValueError, match="same basis"):
            pf.OnlineFilter(library, method)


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
    with pytest.raises(ValueError, match="strictly increasing"):
        pf.Session([0.0, 1.0, 0.5], np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"y with shape \(2, n_human\)"):
        pf.Session([0.0, 1.0], np.zeros((3, 3)))


@pytest.mark.parametrize("method", estimator_names())
def test_model_predict_from_weight_posterior_equals_filter_predict(library, method):
    """The filter's posterior carries its timing: the model predicts exactly what it does."""
    options = {"onset_std": 0.05, "rate_noise": 0.05} if method == "kalman" else {}
    rng = np.random.default_rng(31)
    trial, t, y = sparse_masked_trial(rng, "screw_handover", n_obs=12, fraction=0.5)
    online = pf.OnlineFilter(library, method, **options)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    tq = np.linspace(0.0, 1.2 * trial.duration, 50)
    for name in library.names:
        for average in (False, True):
            post = online.weight_posterior(name, average=average)
            ours = online.predict(tq, name, average=average, full_cov=True)
            ref = library[name].predict(tq, post, full_cov=True)
            np.testing.assert_allclose(ours.mean, ref.mean, atol=1e-12)
            np.testing.assert_allclose(ours.var, ref.var, atol=1e-12)
            np.testing.assert_allclose(ours.cov, ref.cov, atol=1e-12)
        assert post.phase_map.n_components > 1  # the timing is uncertain


@pytest.mark.parametrize("method", estimator_names())
def test_filter_session_equals_online_filter(library, method):
    rng = np.random.default_rng(5)
    _, t, y = sparse_masked_trial(rng, "plate_handover", n_obs=15)
    result = pf.filter_session(library, pf.Session(t, y), method)
    online = pf.OnlineFilter(library, method)
    previous = np.zeros(3)
    for j, (tj, yj) in enumerate(zip(t, y, strict=True)):
        belief = online.update(tj, yj)
        np.testing.assert_allclose(
            result.log_probabilities[j], belief.log_probabilities, atol=1e-12
        )
        for k, name in enumerate(library.names):
            phase = belief.phase(task=name)
            assert result.phase_mean[j, k] == pytest.approx(phase.value, abs=1e-12)
            assert result.phase_std[j, k] == pytest.approx(phase.std, abs=1e-12)
            assert result.alpha_std[j, k] == pytest.approx(belief.alpha[name].std, abs=1e-12)
        evidence = online.estimator.log_evidence(online.state)
        np.testing.assert_allclose(
            result.log_evidence_increments[j], evidence - previous, atol=1e-9
        )
        previous = evidence
    mean, cov = online.estimator.moments(online.state)
    np.testing.assert_allclose(result.filtered_mean[-1], mean, atol=1e-12)
    np.testing.assert_allclose(result.filtered_cov[-1], cov, atol=1e-12)
    # predicted = the previous filtered state propagated in time (weights are static); the
    # default grid's prediction also carries out what the last sample decided (it drops
    # ruled-out onsets and refines coarse ones), so there it holds without the latent onset
    n_lead = len(result.state_names)
    static = result
    if method == "grid":
        static = pf.filter_session(library, pf.Session(t, y), method, onset_step=0.0)
    np.testing.assert_allclose(
        static.predicted_mean[1:, :, n_lead:], static.filtered_mean[:-1, :, n_lead:], atol=1e-12
    )
    assert result.predicted_cov.shape == result.filtered_cov.shape == (15, 3) + cov.shape[1:]
    assert "FilterResult" in repr(result) and len(repr(result)) < 300
    with pytest.raises(ValueError, match="3 human DoFs"):
        pf.filter_session(library, pf.Session(t, y[:, :2]), method)
    with pytest.raises(TypeError, match="session as a Session"):
        pf.filter_session(library, (t, y), method)


def test_kalman_prediction_integrates_phase_uncertainty(library):
    """The Gauss-Hermite mixture over (z, log rate) agrees with Monte Carlo over the joint state."""
    online = pf.OnlineFilter(library, "kalman", onset_std=0.08)
    rng = np.random.default_rng(2)
    trial, t, y = sparse_masked_trial(rng, "plate_handover", n_obs=6, fraction=0.3)
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
    name = "plate_handover"
    k, model, state = library.index(name), library[name], online.state
    tq = np.linspace(0.0, trial.duration, 25)
    pred = online.predict(tq, name)
    draws = rng.multivariate_normal(state.mean[k], state.cov[k], size=40_000)
    z = draws[:, :1] + np.exp(draws[:, 1:2]) * (tq[None, :] - state.t)  # (S, n_t)
    psi = model.basis(z)  # (S, n_t, N)
    w = draws[:, 2:].reshape(len(draws), model.n_human, model.n_basis)
    y_mc = np.einsum("stn,sdn->std", psi, w)
    mc_mean, mc_std = y_mc.mean(axis=0), y_mc.std(axis=0)
    # a 5 x 5 Gauss-Hermite rule: its error is a small fraction of the predicted spread
    mean_err = np.abs(pred.human.mean - mc_mean) / mc_std
    std_err = np.abs(pred.human.std - mc_std) / mc_std
    print(f"GH vs MC: mean error <= {mean_err.max():.3f} std, std error <= {std_err.max():.3f}")
    assert mean_err.max() < 0.05 and std_err.max() < 0.1
    fixed = online.predict(tq, name, average=False)
    assert (pred.human.std - fixed.human.std).max() > 0.01  # timing uncertainty widens bands


def test_reprs_are_short(library):
    online = pf.OnlineFilter(library, "grid")
    online.update(0.3, [0.9, -0.2, 0.9])
    for obj in (online, online.belief, online.weight_posterior(), online.belief.phase_maps):
        assert len(repr(obj)) < 600, repr(obj)


@pytest.mark.parametrize("method", estimator_names())
def test_a_belief_read_late_equals_one_read_at_once(library, toy_data, method):
    """A belief's timing and weights are read on first access, after later updates."""
    demo = toy_data["plate_handover"][1]
    eager, lazy = pf.OnlineFilter(library, method), pf.OnlineFilter(library, method)
    kept, read = [], []
    t_query = np.linspace(0.0, demo.duration, 7)
    for j in range(0, 60, 3):
        b = eager.update(demo.t[j], demo.human[j])
        phase = {n: b.phase(task=n) for n in b.names}
        read.append((phase, dict(b.alpha), b.predict(t_query).mean))
        kept.append(lazy.update(demo.t[j], demo.human[j]))
    for b, (phase, alpha, mean) in zip(kept, read, strict=True):
        assert {n: b.phase(task=n) for n in b.names} == phase and b.alpha == alpha
        # to rounding: a later update leaking into the snapshot would move it by far more
        # (the two reads run after different allocation histories, and numpy's SIMD sums
        # may round by a few ulp differently with the arrays' alignment)
        np.testing.assert_allclose(b.predict(t_query).mean, mean, rtol=1e-13, atol=1e-13)
    with pytest.raises(AttributeError, match="snapshot"):
        kept[0].t = 1.0
    import copy
    import pickle

    for clone in (pickle.loads(pickle.dumps(kept[-1])), copy.deepcopy(kept[-1])):
        assert {n: clone.phase(task=n) for n in clone.names} == read[-1][0]
        assert clone.probabilities == kept[-1].probabilities


@pytest.mark.parametrize("method", estimator_names())
def test_every_estimator_warns_once_about_speeds_beyond_the_demos(library, method):
    import warnings

    name = "plate_handover"
    model = library[name]
    demo_durations = np.asarray(model.info["durations"])
    rng = np.random.default_rng(5)
    cases = (
        (demo_durations.max() * 1.5, "slower"),  # 1.5x slower than every demonstration
        (demo_durations.min() / 1.5, "faster"),  # 1.5x faster than the fastest
        (float(np.median(demo_durations)), None),
    )
    for duration, how in cases:
        demo = toy_trial(name, rng, duration=duration)
        online = pf.OnlineFilter(library, method)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for t, y in zip(demo.t[::2], demo.human[::2], strict=True):
                online.update(t, y + rng.normal(0.0, 0.005, 3))
        speed = [w for w in caught if "beyond the demonstrated speeds" in str(w.message)]
        assert len(speed) == (how is not None), (duration, [str(w.message) for w in caught])
        if how:
            assert f"{how} than every demonstration" in str(speed[0].message)


def test_the_speed_warning_fires_at_95_percent_of_the_mass_beyond_the_edge():
    """One-sided: the alpha estimate's Gaussian puts >= 95 % of its mass past an edge."""
    from scipy.special import ndtri

    from phasefilter.inference.grid.posterior import (
        BEYOND_PROBABILITY,
        BEYOND_Z,
        warn_if_beyond_speeds,
    )
    from phasefilter.inference.task_posterior import Estimate

    assert abs(BEYOND_Z - float(ndtri(BEYOND_PROBABILITY))) < 1e-15
    low, high, std = 0.6, 2.0, 0.1
    with pytest.warns(UserWarning, match="faster than every demonstration"):
        assert warn_if_beyond_speeds("t", Estimate(high + 1.7 * std, std), low, high)
    with pytest.warns(UserWarning, match="slower than every demonstration"):
        assert warn_if_beyond_speeds("t", Estimate(low - 1.7 * std, std), low, high)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not warn_if_beyond_speeds("t", Estimate(high + 1.6 * std, std), low, high)
        assert not warn_if_beyond_speeds("t", Estimate(low - 1.6 * std, std), low, high)


def early_clock_stream(library, name, rng, delay, every):
    """A movement of the median demo duration after ``delay`` s at its start pose, every
    ``every``-th sample, with motion-capture noise: times (n,) and samples (n, n_human)."""
    trial = toy_trial(name, rng, duration=float(np.median(library[name].info["durations"])))
    dt = float(trial.t[1] - trial.t[0])
    rest = np.arange(0.0, delay, dt)
    t = np.concatenate([rest, delay + trial.t])[::every]
    y = np.concatenate([np.repeat(trial.human[:1], rest.size, axis=0), trial.human])[::every]
    return t, y + rng.normal(0.0, MOCAP_NOISE, y.shape)


@pytest.mark.parametrize("method", ["grid", "mixture"])
def test_a_person_resting_before_an_ordinary_movement_gets_no_speed_warning(library, method):
    """A clock started 1.2 s early: at rest every task looks like a very slow movement, so
    the speed is checked only once a task is recognised (the mixture warned "slower than
    every demonstration" at rest before, and the spent warning could not fire later)."""
    import warnings

    name = "screw_handover"
    t, y = early_clock_stream(library, name, np.random.default_rng(42), delay=1.2, every=3)
    online = pf.OnlineFilter(library, method)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for tj, yj in zip(t, y, strict=True):
            belief = online.update(tj, yj)
    assert belief.task == name
    assert not [w for w in caught if "beyond the demonstrated speeds" in str(w.message)]


def test_a_slow_warning_names_an_early_clock_where_the_estimator_cannot_tell(library):
    """The Kalman filter (and the paper's grid) have no latent onset: on a clock started
    2.5 s early they read the rest as a very slow start, and their "slower" warning says that
    an early clock looks the same. The latent-onset estimators, warning about a person really
    1.5x slower than every demonstration, do not blame the clock."""
    import warnings

    from phasefilter.inference.grid.posterior import EARLY_CLOCK_HINT

    name = "screw_handover"
    rng = np.random.default_rng(42)
    t, y = early_clock_stream(library, name, rng, delay=2.5, every=2)

    def slow_warnings(method, times, samples, **options):
        online = pf.OnlineFilter(library, method, **options)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for tj, yj in zip(times, samples, strict=True):
                online.update(tj, yj)
        return [str(w.message) for w in caught if "slower than" in str(w.message)]

    for method, options in (("kalman", {}), ("grid", {"onset_step": 0.0})):
        found = slow_warnings(method, t, y, **options)
        assert found, method  # each reads this rest as slowness
        assert all(m.endswith(EARLY_CLOCK_HINT) for m in found), found
    slow = toy_trial(name, rng, duration=float(max(library[name].info["durations"])) * 1.5)
    noisy = slow.human[::2] + rng.normal(0.0, MOCAP_NOISE, slow.human[::2].shape)
    for method in ("mixture", "grid"):
        found = slow_warnings(method, slow.t[::2], noisy)
        assert found, method
        assert not any(EARLY_CLOCK_HINT in m for m in found), found


def test_an_hour_without_samples_warns_once(library, toy_data):
    demo = toy_data["plate_handover"][0]
    online = pf.OnlineFilter(library)
    online.update(demo.t[0], demo.human[0])
    with pytest.warns(UserWarning, match="since the previous sample.*reset"):
        online.update(3600.0, demo.human[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        online.update(7200.0, demo.human[2])
    assert not [w for w in caught if "since the previous sample" in str(w.message)]


@pytest.mark.parametrize("method", ["grid", "mixture"])
def test_too_few_alpha_nodes_warn(library, method):
    with pytest.warns(UserWarning, match="n_alpha=3 alpha nodes are too few"):
        pf.OnlineFilter(library, method, n_alpha=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        pf.OnlineFilter(library, method)


@pytest.mark.parametrize("method", estimator_names())
def test_one_tasks_alpha_alone_is_its_entry_of_the_belief_alpha(library, toy_data, method):
    """The speed check reads the recognised task's alpha alone; it is the same estimate."""
    demo = toy_data["screw_handover"][0]
    online = pf.OnlineFilter(library, method)
    for j in range(0, demo.n_steps, 9):
        belief = online.update(demo.t[j], demo.human[j])
        fresh = [belief._alpha_of(k) for k in range(len(belief.names))]  # before alpha is read
        assert fresh == [belief.alpha[name] for name in belief.names]
        assert [belief._alpha_of(k) for k in range(len(belief.names))] == fresh  # and after
