"""The Gaussian-sum estimator contains the grid and the Kalman filter as exact limits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import GridBank, KalmanBank, MixtureBank
from phasefilter.inference.mixture.onsets import MAX_SLOTS
from phasefilter.inference.mixture.prune import reference_keep
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial


def _samples(seed=4, step=3, n=30):
    rng = np.random.default_rng(seed)
    trial = toy_trial("plate_handover", rng)
    idx = np.arange(0, step * n, step)[: trial.n_steps]
    y = trial.human[idx] + rng.normal(0.0, MOCAP_NOISE, (idx.size, 3))
    y[rng.random(y.shape) < 0.2] = np.nan
    return trial.t[idx], y


@pytest.mark.parametrize(
    ("reach", "tau", "spacing"),
    [(1.0, 0.0, "quantile"), (2.0, 0.0, "quantile"), (1.0, 0.3, "quantile"), (1.0, 0.0, "log")],
)
def test_zero_rate_noise_one_onset_no_pruning_is_the_recursive_grid(library, reach, tau, spacing):
    """The limit holds with tempered timing too (``tau``: every model's ``noise_time``), on
    either grid layout."""
    models = tuple(replace(library[n], noise_time=tau) for n in library.names)
    A = 7
    mix = MixtureBank(
        models,
        n_alpha=A,
        onsets=(0.0,),
        motion="constant",
        onset_std=0.0,
        spread=False,
        gate=0.0,
        prune=np.inf,
        reach=reach,
        spacing=spacing,
    )
    grid = GridBank(models, n_alpha=A, gate=0.0, reach=reach, onset_step=0.0, spacing=spacing)
    assert (grid.n_alpha == A) == (reach == 1.0)
    a, b = mix.init(), grid.init()
    for tj, yj in zip(*_samples(), strict=True):
        a, b = mix.update(a, tj, yj), grid.update(b, tj, yj)
        joint = b.loglik + grid.log_prior.reshape(-1)
        np.testing.assert_allclose(a.log_weight, joint, rtol=0, atol=1e-9)
        if tau:  # the tempered weights within each task are the grid's alpha posterior
            np.testing.assert_allclose(
                a.timing_weight, b.timing + grid.log_prior.reshape(-1), rtol=0, atol=1e-9
            )
        else:
            assert a.timing_weight is None and b.timing is None
        np.testing.assert_allclose(a.mean[:, 2:], b.mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.cov[:, 2:, 2:], b.cov, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(a.cov[:, :2, :2], 0.0)  # the timing stays known
        np.testing.assert_allclose(mix.log_evidence(a), grid.log_evidence(b), atol=1e-9)
    for k in range(len(models)):  # the plug-in at the best hypothesis is the grid's
        ours = mix.weight_posterior(a, k, average=False)
        theirs = grid.weight_posterior(b, k, average=False)
        np.testing.assert_allclose(ours.mean, theirs.mean, atol=1e-9)
        np.testing.assert_allclose(ours.cov, theirs.cov, atol=1e-9)
        assert ours.phase_map.map_alpha == pytest.approx(theirs.phase_map.map_alpha, rel=1e-12)


@pytest.mark.parametrize("temper", [False, True])
def test_one_component_is_the_kalman_filter(library, temper):
    """Also with the timing updates tempered (residuals correlated over 0.3 s), and with the
    iterated update where a linearisation fails (:mod:`phasefilter.inference.kalman.iterated`),
    which both run."""
    models = tuple(replace(library[n], noise_time=0.3) for n in library.names)
    mix = MixtureBank(
        models, n_alpha=1, onsets=(0.0,), motion="drift", gate=0.0, prune=np.inf, temper=temper
    )
    kf = KalmanBank(models, gate=0.0, temper=temper)
    a, b = mix.init(), kf.init()
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    t_query = np.linspace(0.0, 3.0, 8)
    for tj, yj in zip(*_samples(seed=9), strict=True):
        a, b = mix.update(a, tj, yj), kf.update(b, tj, yj)
        np.testing.assert_allclose(a.mean, b.mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.cov, b.cov, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mix.log_evidence(a), kf.log_evidence(b), atol=1e-9)
    for k in range(len(models)):
        np.testing.assert_allclose(
            mix.phase_map(a, k).phase(1.0), kf.phase_map(b, k).phase(1.0), atol=1e-9
        )
        for average in (True, False):
            np.testing.assert_allclose(
                mix.robot_mean(a, k, t_query, average),
                kf.robot_mean(b, k, t_query, average),
                atol=1e-9,
            )


def test_components_stay_bounded_and_a_wrong_task_never_leaves_the_plausible_region(library):
    """Slots are spawned while a task waits (at most ``MAX_SLOTS`` a task); once the
    movement is under way no task waits, and the count only shrinks."""
    online = pf.OnlineFilter(library, "mixture")
    bound = online.state.task.size + MAX_SLOTS * online.estimator._seeds.task.size
    count = np.inf
    rate_prior = online.estimator._rate_prior
    t, y = _samples(seed=2, step=2, n=60)
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
        state = online.state
        assert state.task.size <= bound
        if not state.waiting.any():
            assert state.task.size <= count
            count = state.task.size
        assert np.isfinite(state.mean).all() and np.isfinite(state.log_weight).all()
        centre, var = rate_prior[state.task, 0], rate_prior[state.task, 1]
        assert (np.abs(state.mean[:, 1] - centre) <= 6.0 * np.sqrt(4.0 * var) + 1e-12).all()
        assert sum(belief.probabilities.values()) == pytest.approx(1.0, abs=1e-12)
    assert belief.task == "plate_handover"
    assert set(np.unique(online.state.task)) == {0, 1, 2}  # every task keeps its best
    assert np.isfinite(count)  # the waiting components were dropped as the person moved


def test_a_stream_started_early_finds_its_onset(library):
    """The clock starts 0.3 s before the movement: the onset hypotheses take it."""
    rng = np.random.default_rng(6)
    trial = toy_trial("screw_handover", rng)
    delay = 0.3
    t = np.concatenate([np.arange(0.0, delay, 0.04), delay + trial.t[::2]])
    rest = np.repeat(trial.human[:1], t.size - trial.t[::2].size, axis=0)
    y = np.concatenate([rest, trial.human[::2]]) + rng.normal(0, MOCAP_NOISE, (t.size, 3))
    online = pf.OnlineFilter(library, "mixture")
    half = t.size // 2
    for tj, yj in zip(t[:half], y[:half], strict=True):
        belief = online.update(tj, yj)
    assert belief.task == "screw_handover"
    z_true = (t[half - 1] - delay) / trial.duration
    z = belief.phase()
    assert abs(z.value - z_true) <= max(3 * z.std, 0.03)


def test_a_late_onset_takes_mass_from_the_waiting_component_and_none_is_lost(library):
    """Before any sample, every task's prior mass sums to one as the clock passes lattice
    points (the waiting component hands each slot its share), and the waiting component
    stays at phase 0 with its task's rate prior."""
    est = MixtureBank(tuple(library[n] for n in library.names))
    step = est.onset_prior.step
    state = est.propagate(est.init(), 2.5 * step)
    assert np.unique(state.onset[np.isfinite(state.onset)]).tolist() == pytest.approx(
        [0.0, step, 2 * step]
    )
    for k in range(est.n_tasks):
        w = state.log_weight[state.task == k]
        assert np.logaddexp.reduce(w) == pytest.approx(0.0, abs=1e-12)
    waiting = state.waiting
    assert waiting.sum() == est.n_tasks
    np.testing.assert_array_equal(state.mean[waiting, 0], 0.0)
    np.testing.assert_allclose(state.mean[waiting, 1], est._rate_prior[:, 0])
    # a slot's phase moved on from its onset at its own rate
    late = state.onset == step
    rate = np.exp(state.mean[late, 1])
    np.testing.assert_allclose(state.mean[late, 0], rate * 1.5 * step, rtol=1e-12)


#: The mixture's defaults, and the Kalman filter with a latent onset: one speed hypothesis
#: (the prior's, with its rate variance) and the drifting rate only.
LATENT_ONSET_CONFIGS = {"default": {}, "kalman, latent onset": {"n_alpha": 1, "motion": "drift"}}


@pytest.mark.parametrize("config", sorted(LATENT_ONSET_CONFIGS))
def test_a_clock_started_long_before_the_movement_is_read_as_rest(library, config):
    """The clock runs 1.2 s at rest before the movement (the fixed onsets covered 0.3 s):
    at rest the phase stays within 2 std of 0 and nobody is called slower than every
    demonstration; in the movement the phase is tracked within 2 std."""
    import warnings

    rng = np.random.default_rng(8)
    trial = toy_trial("screw_handover", rng)
    delay = 1.2
    rest_t = np.arange(0.0, delay, 0.04)
    t = np.concatenate([rest_t, delay + trial.t[::2]])
    rest = np.repeat(trial.human[:1], rest_t.size, axis=0)
    y = np.concatenate([rest, trial.human[::2]]) + rng.normal(0, MOCAP_NOISE, (t.size, 3))
    online = pf.OnlineFilter(library, "mixture", **LATENT_ONSET_CONFIGS[config])
    checks = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the speed warning would raise
        for tj, yj in zip(t[: -trial.t[::2].size // 4], y, strict=False):
            belief = online.update(tj, yj)
            z = belief.phase(task="screw_handover")
            z_true = max(tj - delay, 0.0) / trial.duration
            checks.append(abs(z.value - z_true) <= 2 * z.std + 1e-3)
    assert belief.task == "screw_handover"
    assert np.mean(checks) >= 0.9
    assert not online.state.waiting.any()  # the movement is under way for every task
    onsets, prob = online.estimator.onset_posterior(online.state, belief.index())
    assert prob.sum() == pytest.approx(1.0) and np.isfinite(onsets).all()
    assert abs(prob @ onsets - delay) <= 2 * 0.04  # within two samples


def test_fixed_onsets_and_a_latent_onset_step_are_refused_together(library):
    models = tuple(library[n] for n in library.names)
    with pytest.raises(ValueError, match="onsets .* or onset_step"):
        MixtureBank(models, onsets=(0.0, 0.3), onset_step=0.2)
    with pytest.raises(ValueError, match="slot_nodes"):
        MixtureBank(models, slot_nodes=1)
    # onset_step=0: the clock starts at the onset, as one fixed onset at 0
    a, b = MixtureBank(models, onset_step=0.0), MixtureBank(models, onsets=(0.0,))
    assert a.init().onset is None and b.init().onset is None
    np.testing.assert_array_equal(a.init().mean, b.init().mean)


def test_a_prediction_over_the_timing_belief_keeps_the_five_point_rules_answer(library):
    """Predictions integrate each component's timing on 3 x 3 Gauss-Hermite nodes (all
    components at once) instead of 5 x 5 one by one: the robot mean stays within 5 % of the
    5 x 5 prediction's own std at every time and joint (1.8 % measured; 0.2 % of the prior's
    spread, which was the bound until the correlation times were chosen for honest held-out
    timing and the timing beliefs grew wider), the bands within 5 % of their largest std."""
    from phasefilter._core.linalg import mixture_robot_mean
    from phasefilter.inference.mixture.bank import PREDICTION_FLOOR
    from phasefilter.model.phase_map import PhaseMap, gaussian_components

    online = pf.OnlineFilter(library, "mixture")
    est = online.estimator
    t, y = _samples(seed=3, step=2, n=45)
    t_query = np.linspace(0.0, 3.0, 40)
    checked = 0
    for j, (tj, yj) in enumerate(zip(t, y, strict=True)):
        online.update(tj, yj)
        if j not in (8, 25, 44):
            continue
        state = online.state
        for k, name in enumerate(library.names):
            idx, w = est._members(state, k, PREDICTION_FLOOR)
            if idx.size < 2:
                continue
            parts = [
                gaussian_components(
                    state.t,
                    state.mean[c, :2],
                    state.cov[c, :2, :2],
                    state.mean[c, 2:],
                    state.cov[c, 2:, 2:],
                    state.cov[c, :2, 2:],
                    est.duration[k],
                )
                for c in idx
            ]
            pm = PhaseMap(
                np.concatenate([p.offsets for p, _, _ in parts]),
                np.concatenate([p.rates for p, _, _ in parts]),
                np.concatenate([wi * p.weights for wi, (p, _, _) in zip(w, parts, strict=True)]),
                est.duration[k],
            )
            means = np.concatenate([m for _, m, _ in parts])
            model = library[name]
            blocks = model.robot_mean_given_human(means)
            five = mixture_robot_mean(
                pm.weights,
                est.basis,
                pm.component_phases(t_query),
                blocks.reshape(means.shape[0], model.n_robot, model.n_basis),
            )
            index = np.repeat(np.arange(idx.size), 25)
            covs = np.stack([c for _, _, c in parts])
            reference = model.mixture_from_human(pm, means, covs, index, state.n_observed)
            ours = est.weight_posterior(state, k)
            std5 = model.predict(t_query, posterior=reference).robot.std
            assert np.all(np.abs(est.robot_mean(state, k, t_query) - five) <= 0.05 * std5)
            std3 = model.predict(t_query, posterior=ours).robot.std
            np.testing.assert_allclose(std3, std5, atol=0.05 * std5.max())
            checked += 1
    assert checked >= 3


def test_tempered_components_are_more_honest_on_correlated_residuals():
    """Residuals correlated over 0.4 s: tempering each component's timing update (not only
    its weight) keeps more true phases inside +-2 std, at 25 / 50 / 75 % of new trials."""
    from tests.model.test_correlation import ar_demo

    rng = np.random.default_rng(3)
    model = pf.InteractionProMP.fit([ar_demo(rng, 0.4) for _ in range(12)], n_basis=10)
    assert model.noise_time > 0.0
    library = pf.TaskLibrary({"reach": model})
    inside = {True: [], False: []}
    for s in range(20):
        trial = ar_demo(np.random.default_rng(100 + s), 0.4)
        checks = {2 * (trial.n_steps * q // 8) for q in (2, 4, 6)}  # even: streamed samples
        for temper, hits in inside.items():
            online = pf.OnlineFilter(library, "mixture", temper=temper)
            for j in range(0, trial.n_steps, 2):
                belief = online.update(trial.t[j], trial.human[j])
                if j in checks:
                    z = belief.phase()
                    hits.append(abs(z.value - trial.t[j] / trial.duration) <= 2 * z.std)
    assert np.mean(inside[True]) >= np.mean(inside[False]) + 0.05
    assert np.mean(inside[True]) >= 0.8


def test_the_beliefs_compiled_timing_moments_are_the_phase_maps(library):
    """Phase (clipped, at several times) and alpha moments straight off the components equal
    those of the phase map the belief would build, from the rest through the movement."""
    rng = np.random.default_rng(5)
    demo = toy_trial("screw_handover", rng)
    t = np.concatenate([np.linspace(0.0, 0.8, 9), 1.0 + demo.t[::4]])
    y = np.concatenate([np.repeat(demo.human[:1], 9, axis=0), demo.human[::4]])
    online = pf.OnlineFilter(library)
    checked = lone = 0
    for tj, yj in zip(t, y, strict=True):
        belief = online.update(tj, yj)
        query = np.array([belief.t - 0.5, belief.t, belief.t + 0.4, belief.t + 10.0])
        for name in belief.names:
            reference = belief.phase_maps[name]
            mean, std = reference.phase(query)
            got = belief.phase(query, name)
            np.testing.assert_allclose(got.value, mean, rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.std, std, rtol=0, atol=1e-12)
            np.testing.assert_allclose(belief.alpha[name], reference.alpha(), rtol=1e-12)
            now = belief.phase(task=name)  # every task's at once (timing_moments_now)
            np.testing.assert_allclose([now.value, now.std], [mean[1], std[1]], atol=1e-12)
            members = online._state.task.tolist().count(belief.names.index(name))
            checked += members > 1
            lone += members == 1
    assert checked > 0 and lone > 0  # the compiled path (several) and a lone Gaussian ran


def test_the_task_evidence_is_the_log_sum_of_its_components_weights(library):
    from scipy.special import logsumexp

    online = pf.OnlineFilter(library)
    trial = toy_trial("plate_handover", np.random.default_rng(8))
    for tj, yj in zip(trial.t[:40:2], trial.human[:40:2], strict=True):
        online.update(tj, yj)
        state = online.state
        want = [logsumexp(state.log_weight[state.task == k]) for k in range(len(library))]
        np.testing.assert_allclose(online.estimator.log_evidence(state), want, rtol=1e-13)


def test_every_tasks_moments_in_one_pass_equal_each_tasks_own(library):
    """``timing_moments_now`` (one compiled pass, members picked inside) against
    ``timing_moments`` task by task, lone members included, over a rest and a movement."""
    from phasefilter._core.map_kernels import compiled_task_moments_now

    if compiled_task_moments_now() is None:  # numba switched off: every entry is None
        online = pf.OnlineFilter(library)
        online.update(0.0, toy_trial("plate_handover", np.random.default_rng(6)).human[0])
        assert online.estimator.timing_moments_now(online.state) == [None] * len(library)
        return
    rng = np.random.default_rng(6)
    demo = toy_trial("plate_handover", rng)
    t = np.concatenate([np.linspace(0.0, 0.9, 10), 1.0 + demo.t[::3]])
    y = np.concatenate([np.repeat(demo.human[:1], 10, axis=0), demo.human[::3]])
    online = pf.OnlineFilter(library)
    bank = online.estimator
    sizes = set()
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
        state = online.state
        every = bank.timing_moments_now(state)
        for k in range(bank.n_tasks):
            own = bank.timing_moments(state, k, np.array([state.t]))
            np.testing.assert_allclose(
                np.hstack([np.ravel(v) for v in every[k]]),
                np.hstack([np.ravel(v) for v in own]),
                rtol=1e-12,
                atol=1e-14,
            )
            sizes.add(min(int(np.sum(state.task == k)), 2))
    assert sizes == {1, 2}  # lone members and sums of several both ran


def test_the_pruned_mixture_stays_near_the_full_one_on_realistic_streams(library):
    """Hypothesis management (pruning and the slot cap) against every hypothesis kept.

    Streams: a clock started 0.6 s early, warps up to 0.8, every 3rd sample, 10 % dropped.
    Measured (seed 5, 6 streams): task probabilities within 0.018 and the true task's phase
    within 0.009 at every sample, with 8-13 components left against 219-363.
    """
    from phasefilter.model.phase_map import log_normalize
    from phasefilter.sim.human import random_time_warp
    from phasefilter.sim.synthetic import delay_onset

    models = tuple(library[n] for n in library.names)
    full, pruned = MixtureBank(models, prune=np.inf), MixtureBank(models)
    rng = np.random.default_rng(5)
    worst_p = worst_z = 0.0
    for k, name in enumerate(library.names):
        for _ in range(2):
            trial = delay_onset(toy_trial(name, rng, warp=random_time_warp(rng, 0.8)), 0.6)
            idx = np.arange(0, trial.n_steps, 3)
            y = trial.human[idx] + rng.normal(0.0, MOCAP_NOISE, (idx.size, 3))
            y[rng.random(idx.size) < 0.1] = np.nan
            a, b = full.init(), pruned.init()
            for tj, yj in zip(trial.t[idx], y, strict=True):
                a, b = full.update(a, tj, yj), pruned.update(b, tj, yj)
                pairs = ((full, a), (pruned, b))
                p = [np.exp(log_normalize(bank.task_scores(s))) for bank, s in pairs]
                z = [bank.timing_moments(s, k, np.array([tj]))[0][0] for bank, s in pairs]
                worst_p = max(worst_p, float(np.abs(p[0] - p[1]).max()))
                worst_z = max(worst_z, abs(z[0] - z[1]))
            assert b.mean.shape[0] <= 20 < a.mean.shape[0]
    assert worst_p <= 0.025 and worst_z <= 0.015, (worst_p, worst_z)


def test_the_compiled_pruning_rule_is_the_numpy_one(library):
    """Random banks: weights with ties and -inf, onsets on a lattice (many slots), waiting
    and implausible components; the compiled keep mask equals the reference's."""
    pytest.importorskip("numba")
    from phasefilter.inference.mixture.state import MixtureState

    bank = MixtureBank(tuple(library[n] for n in library.names))
    rng = np.random.default_rng(0)
    capped = 0
    for _ in range(300):
        B = int(rng.integers(1, 60))
        task = rng.integers(0, bank.n_tasks, B)
        within = np.round(rng.normal(0.0, 8.0, B))  # ties
        within[rng.random(B) < 0.1] = -np.inf
        onset = 0.3 * rng.integers(0, 9, B).astype(float)
        onset[rng.random(B) < 0.1] = np.inf
        mean = np.zeros((B, 2))
        mean[:, 1] = bank._rate_prior[task, 0] + rng.normal(0.0, 2.0, B)  # some implausible
        mean[rng.random(B) < 0.05, 0] = np.nan
        state = MixtureState(mean, np.zeros((B, 2, 2)), within, task, np.zeros(B), onset=onset)
        want = reference_keep(state, bank.n_tasks, bank._rate_centre, bank._rate_limit, bank.prune)
        np.testing.assert_array_equal(bank._keep(state), want)
        slots = np.unique(np.c_[task, onset][np.isfinite(onset)], axis=0).shape[0]
        kept = np.unique(np.c_[task, onset][want & np.isfinite(onset)], axis=0).shape[0]
        capped += kept < slots
    assert capped > 50  # the slot cap and the pruning did evict, often
