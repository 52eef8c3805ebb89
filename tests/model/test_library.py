import numpy as np
import pytest

import phasefilter as pf
from phasefilter.sim.observe import MOCAP_NOISE


def first_fraction(demo, fraction, rng, every=2):
    n = max(int(fraction * demo.n_steps), 1)
    idx = np.arange(0, n, every)
    return demo.t[idx], demo.human[idx] + rng.normal(0.0, MOCAP_NOISE, (idx.size, demo.n_human))


@pytest.mark.parametrize("rule", ["plugin", "marginal"])
def test_probabilities_sum_to_one_and_permute_with_labels(library, toy_data, rule):
    rng = np.random.default_rng(0)
    t, y = first_fraction(toy_data["screw_handover"][0], 0.3, rng)
    rec = library.recognize(t, y, rule=rule)
    assert sum(rec.probabilities.values()) == pytest.approx(1.0, abs=1e-12)
    order = list(reversed(library.names))
    permuted = pf.TaskLibrary({name: library[name] for name in order})
    rec2 = permuted.recognize(t, y, rule=rule)
    for name in library.names:
        assert rec2.probabilities[name] == pytest.approx(rec.probabilities[name], abs=1e-12)
        assert rec2.map_alpha[name] == rec.map_alpha[name]
    assert rec2.task == rec.task


def test_plugin_rule_scores_are_map_likelihoods(library, toy_data):
    rng = np.random.default_rng(1)
    t, y = first_fraction(toy_data["plate_handover"][1], 0.25, rng)
    rec = library.recognize(t, y, temper_tasks=False)
    scores = np.array(
        [pf.alpha_posterior(library[n], t, y).map_log_likelihood for n in library.names]
    )
    expected = np.exp(scores - scores.max())
    np.testing.assert_allclose(
        list(rec.probabilities.values()), expected / expected.sum(), atol=1e-12
    )


def test_task_prior_enters_and_nothing_observed_gives_prior(library):
    biased = pf.TaskLibrary(
        dict(library), prior={n: p for n, p in zip(library.names, [1, 2, 7], strict=True)}
    )
    rec = biased.recognize(np.zeros(0), np.zeros((0, 3)))
    np.testing.assert_allclose(list(rec.probabilities.values()), [0.1, 0.2, 0.7])


@pytest.mark.parametrize("rule", ["plugin", "marginal"])
def test_loocv_recognition_at_25_percent(toy_data, rule):
    rng = np.random.default_rng(42)
    correct, total = 0, 0
    # the recognition does not depend on noise_time (tests/model/test_correlation.py), so
    # the 48 refits skip its leave-one-out choice
    fit = {"obs_noise": MOCAP_NOISE, "noise_time": 0.0}
    models = {name: pf.InteractionProMP.fit(demos, **fit) for name, demos in toy_data.items()}
    for name, demos in toy_data.items():
        for i, held_out in enumerate(demos):
            fold = dict(models)
            fold[name] = pf.InteractionProMP.fit(demos[:i] + demos[i + 1 :], **fit)
            t, y = first_fraction(held_out, 0.25, rng)
            correct += pf.TaskLibrary(fold).recognize(t, y, rule=rule).task == name
            total += 1
    assert total == 48
    assert correct / total >= 0.95, correct / total


def test_predict_plugin_and_average(library, toy_data):
    rng = np.random.default_rng(3)
    demo = toy_data["hold_screwdriver"][2]
    t, y = first_fraction(demo, 0.5, rng)
    rec = library.recognize(t, y)
    model = library[rec.task]
    plug = rec.predict(demo.t, average=False)
    ref = model.predict(demo.t, model.condition(t, y, rec.map_alpha[rec.task]))
    np.testing.assert_allclose(plug.mean, ref.mean, atol=1e-10)
    np.testing.assert_allclose(plug.var, ref.var, atol=1e-10)
    avg = rec.predict(demo.t, average=True, min_weight=0.0)
    # the continuous alpha posterior (compressed for predictions): each component at its
    # own alpha, with the weights conditioned at its nearest grid value
    post = rec.alpha_posterior()

    def mixture(pm, node):
        parts = [
            model.predict(demo.t, model.condition(t, y, post.alphas[i]), alpha=r * model.duration)
            for r, i in zip(pm.rates, node, strict=True)
        ]
        mean = np.tensordot(pm.weights, np.stack([p.mean for p in parts]), axes=1)
        second = np.tensordot(pm.weights, np.stack([p.var + p.mean**2 for p in parts]), axes=1)
        return mean, second - mean**2

    from phasefilter.inference.grid.posterior import PREDICTION_COMPONENTS

    pm, node = post.phase_map(model.duration, PREDICTION_COMPONENTS)
    assert pm.n_components > 1 and abs(pm.weights.sum() - 1) < 1e-12
    mean, var = mixture(pm, node)
    np.testing.assert_allclose(avg.mean, mean, atol=1e-10)
    np.testing.assert_allclose(avg.var, var, atol=1e-10)
    assert avg.robot.mean.shape == (demo.n_steps, 7)
    # and the compression is faithful to the full refined map
    full = post.phase_map(model.duration)
    assert full[0].n_components > 3 * pm.n_components
    full_mean, full_var = mixture(*full)
    assert (np.abs(avg.mean - full_mean) <= 0.01 * np.sqrt(full_var)).all()
    # the std within 2 % (1.2 % measured since the timing beliefs grew wider, 0.7 % before)
    np.testing.assert_allclose(np.sqrt(avg.var), np.sqrt(full_var), rtol=0.02)


def test_library_save_load_round_trip(library, tmp_path):
    path = library.save(tmp_path / "lib.npz")
    loaded = pf.TaskLibrary.load(path)
    assert loaded.names == library.names and loaded.prior == pytest.approx(library.prior)
    t, y = (
        np.array([0.1, 0.4, 0.7]),
        np.array([[0.9, -0.2, 0.9], [0.85, -0.2, np.nan], [0.8, -0.2, 1.0]]),
    )
    a, b = library.recognize(t, y), loaded.recognize(t, y)
    assert a.probabilities == b.probabilities
    np.testing.assert_array_equal(
        a.predict(np.linspace(0, 3, 20)).mean, b.predict(np.linspace(0, 3, 20)).mean
    )
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[:-200])
    with pytest.raises(ValueError, match="truncated"):
        pf.TaskLibrary.load(tmp_path / "cut.npz")
    with pytest.raises(ValueError, match="Expected a file of kind .TaskLibrary."):
        pf.TaskLibrary.load(library["plate_handover"].save(tmp_path / "model.npz"))


def test_validation(library, small_model):
    with pytest.raises(ValueError, match="at least one task"):
        pf.TaskLibrary({})
    with pytest.raises(ValueError, match="at least one task"):
        pf.TaskLibrary.fit({})
    with pytest.raises(ValueError, match="same n_human"):
        pf.TaskLibrary({"a": small_model, "b": library["plate_handover"]})
    with pytest.raises(TypeError, match=r"models\['a'\] as an InteractionProMP"):
        pf.TaskLibrary({"a": 3})
    with pytest.raises(ValueError, match="prior with the task names"):
        pf.TaskLibrary(dict(library), prior={"x": 1.0})
    with pytest.raises(ValueError, match="rule to be one of"):
        library.recognize([0.1], [[0, 0, 0]], rule="best")
    with pytest.raises(ValueError, match=r"y_obs with shape \(n_obs, n_human\) = \(1, 3\)"):
        library.recognize([0.1], [[0, 0]])
    with pytest.raises(ValueError, match="Unknown task 'nope'"):
        library.recognize([0.1], [[0, 0, 0]]).predict([0.0, 1.0], task="nope")
    with pytest.raises(KeyError, match="Unknown task"):
        library["nope"]
