import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy import special, stats

import phasefilter as pf
from phasefilter.testing import references as gaussian
from tests.conftest import random_observations


def dense_log_likelihood(model, t, y, alpha):
    """``log p(y | alpha)`` from the dense joint Gaussian of every observed component."""
    observed = ~np.isnan(y)
    if not observed.any():
        return 0.0
    psi = model.basis(alpha * t / model.duration)
    H = gaussian.observation_matrix(psi, observed, model.n_dofs)
    R = np.diag(model.noise_var[np.nonzero(observed)[1]])
    return gaussian.log_likelihood(y[observed], H @ model.mean, H @ model.cov @ H.T + R)


def loop_reference(model, t, y, grid, tau=0.0):
    """Python loop over alphas with the plain reference likelihood.

    With ``tau > 0`` the alpha posterior is made of the tempered evidence: sample j's
    increment ``log p(y_1..j) - log p(y_1..j-1)`` (dense Gaussians of the prefixes, time
    order) times ``(1 - rho) / (1 + rho)``, ``rho = exp(-dt / tau)`` (the first: 1).
    """
    logliks = np.array([dense_log_likelihood(model, t, y, a) for a in grid.alphas])
    timing = logliks
    if tau > 0.0:
        order = np.argsort(t, kind="stable")
        order = order[~np.isnan(y[order]).all(axis=1)]
        timing = np.zeros(grid.alphas.size)
        for i, a in enumerate(grid.alphas):
            prefix = [
                dense_log_likelihood(model, t[order[:j]], y[order[:j]], a)
                for j in range(order.size + 1)
            ]
            rho = np.exp(-np.diff(t[order]) / tau)
            w = np.concatenate([[1.0], (1 - rho) / (1 + rho)])
            timing[i] = w @ np.diff(prefix)
    joint = timing + grid.log_prior
    return logliks, joint - special.logsumexp(joint)


@pytest.mark.parametrize("tau", [0.0, 0.1])  # independent samples; correlated residuals
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("n_obs", [3, 6, 15, 40])  # fewer and more components than weights
def test_grid_equals_loop_over_reference(small_model, seed, n_obs, tau):
    model = replace(small_model, noise_time=tau)
    rng = np.random.default_rng(seed)
    t, y = random_observations(rng, model, n_obs, alpha=1.0, p_missing=0.25)
    post = pf.alpha_posterior(model, t, y, n_alpha=9)
    grid = pf.alpha_grid(model, 9)
    loglik, log_prob = loop_reference(model, t, y, grid, tau)
    np.testing.assert_allclose(post.log_likelihood, loglik, atol=1e-8, rtol=0)
    np.testing.assert_allclose(post.log_prob, log_prob, atol=1e-8, rtol=0)
    assert post.prob.sum() == pytest.approx(1.0)
    assert post.map_alpha == grid.alphas[np.argmax(log_prob)]


def test_grid_is_increasing_positive_and_prior_masses_normalised(small_model):
    grid = pf.alpha_grid(small_model, 25, widen=2.0)
    assert (np.diff(grid.alphas) > 0).all() and (grid.alphas > 0).all()
    assert special.logsumexp(grid.log_prior) == pytest.approx(0.0)
    # the paper's layout: prior quantiles, equal masses without widening
    plain = pf.alpha_grid(small_model, 25, widen=1.0, reach=1.0, spacing="quantile")
    np.testing.assert_allclose(plain.log_prior, -np.log(25))
    # the widened grid's masses put most weight near the prior mean
    core = pf.alpha_grid(small_model, 25, widen=2.0, reach=1.0, spacing="quantile")
    assert np.argmax(core.log_prior) == 12
    assert pf.alpha_grid(small_model, 1).alphas[0] == small_model.alpha_mean
    # the default layout: even gaps in log alpha over mu exp(+-2.5 s_w), masses the prior
    # density times the cell widths
    mu, sigma = small_model.alpha_mean, small_model.alpha_std
    log = pf.alpha_grid(small_model, 25, widen=2.0, reach=1.0)
    gaps = np.diff(np.log(log.alphas))
    np.testing.assert_allclose(gaps, gaps[0], rtol=1e-9)
    s_w = np.sqrt(np.log1p((2.0 * sigma / mu) ** 2))
    np.testing.assert_allclose(np.log(log.alphas[[0, -1]] / mu), [-2.5 * s_w, 2.5 * s_w])
    edges = np.concatenate([[log.alphas[0]], 0.5 * (log.alphas[1:] + log.alphas[:-1])])
    width = np.diff(np.concatenate([edges, [log.alphas[-1]]]))
    mass = stats.norm.pdf(log.alphas, mu, sigma) * width
    np.testing.assert_allclose(np.exp(log.log_prior), mass / mass.sum(), rtol=1e-9)
    with pytest.raises(ValueError, match="spacing"):
        pf.alpha_grid(small_model, 25, spacing="linear")


def test_tail_points_reach_beyond_the_demonstrations(library):
    """reach=2: tails out to 2x slower / faster than every demo, <= TAIL_STEP apart, one size."""
    from phasefilter.inference.grid.posterior import TAIL_STEP, alpha_grids

    models = [library[n] for n in library.names]
    grids = alpha_grids(models, 25, reach=2.0)
    assert len({g.n_alpha for g in grids}) == 1 and grids[0].n_alpha > 25
    for model, grid in zip(models, grids, strict=True):
        demo = model.duration / np.asarray(model.info["durations"])
        core = pf.alpha_grid(model, 25, reach=1.0).alphas
        low = max(demo.min() / 2.0, 0.05 * model.alpha_mean)
        assert grid.alphas[0] <= max(low, core[0]) * (1 + 1e-9)
        assert grid.alphas[-1] >= 2.0 * demo.max() * (1 - 1e-9)
        assert (np.diff(grid.alphas) >= 0).all()
        np.testing.assert_allclose(grid.alphas[np.isin(grid.alphas, core)], core)  # core kept
        tails = grid.alphas[~np.isin(grid.alphas, core)]
        assert tails.size and not np.isin(tails, core).any()
        outer = np.log(grid.alphas[grid.alphas >= core[-1]])
        assert np.diff(outer).max() <= TAIL_STEP + 1e-9
        assert special.logsumexp(grid.log_prior) == pytest.approx(0.0)
        # the heavy tail: a point 2x faster than every demo keeps a prior mass within
        # 1/(M+1) of the log-uniform's, far above the fitted normal's
        M = len(model.info["durations"])
        lo, hi = low, grid.alphas[-1]
        broad = 1.0 / (grid.alphas[-2] * np.log(hi / lo)) / (M + 1)
        assert np.exp(grid.log_prior_density[-2]) == pytest.approx(broad, rel=0.05)


def test_a_person_faster_than_every_demonstration_is_tracked(library):
    """1.5x faster than the fastest demo: the grid's phase stays within its reported 3 stds.

    Without the tails (``reach=1``) the paper's quantile grid ends 0.1-0.3 off at 30-250
    stds; the default log-spaced core reaches that far without tails.
    """
    from phasefilter.sim.synthetic import toy_trial

    name = "screw_handover"
    model = library[name]
    rng = np.random.default_rng(7)
    duration = min(model.info["durations"]) / 1.5
    for _ in range(2):
        trial = toy_trial(name, rng, duration=duration)
        t, y = trial.t[::2], trial.human[::2] + rng.normal(0.0, 0.005, (trial.t[::2].size, 3))
        half = t <= 0.5 * trial.duration
        for reach, spacing, honest in (
            (2.0, "quantile", True),
            (1.0, "quantile", False),
            (1.0, "log", True),
        ):
            grid = pf.alpha_grid(model, 25, reach=reach, spacing=spacing)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                post = pf.alpha_posterior(model, t[half], y[half], grid=grid)
            truth = model.duration / trial.duration
            # the phase at half the movement is alpha * t / D_nom: its error and std
            scale = 0.5 * trial.duration / model.duration
            err, std = abs(post.mean - truth) * scale, post.std * scale
            assert (err <= 3.0 * std + 0.005) == honest, (reach, spacing, post, truth)


def test_nothing_observed_gives_the_prior(small_model):
    y = np.full((4, small_model.n_human), np.nan)
    post = pf.alpha_posterior(small_model, np.linspace(0, 1, 4), y, n_alpha=11)
    np.testing.assert_allclose(post.log_prob, post.log_prior)
    assert post.log_evidence == pytest.approx(0.0) and post.n_observed == 0


def test_map_within_one_grid_step_of_true_alpha(library):
    """Trials drawn from the model at a known alpha: MAP within one grid step >= 95 %."""
    model = library["plate_handover"]
    grid = pf.alpha_grid(model, 25)
    rng = np.random.default_rng(2024)
    hits, n_trials = 0, 60
    chol = np.linalg.cholesky(model.cov)
    for _ in range(n_trials):
        true_alpha = rng.uniform(grid.alphas[2], grid.alphas[-3])
        w = model.mean + chol @ rng.normal(size=model.mean.shape)
        duration = model.duration / true_alpha
        t = np.sort(rng.uniform(0.0, 0.5 * duration, 20))
        z = true_alpha * t / model.duration
        y = model.basis(z) @ w[: 3 * model.n_basis].reshape(3, model.n_basis).T
        y += rng.normal(size=y.shape) * np.sqrt(model.noise_var[:3])
        post = pf.alpha_posterior(model, t, y, grid=grid)
        nearest = int(np.argmin(np.abs(grid.alphas - true_alpha)))
        hits += abs(post.map_index - nearest) <= 1
    print(f"MAP within one grid step: {hits}/{n_trials}")
    assert hits / n_trials >= 0.95, hits / n_trials


def test_validation(small_model):
    with pytest.raises(TypeError, match="model as an InteractionProMP"):
        pf.alpha_posterior("model", [0.1], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="n_alpha >= 1"):
        pf.alpha_posterior(small_model, [0.1], [[0.0, 0.0]], n_alpha=0)
    with pytest.raises(ValueError, match="widen >= 1"):
        pf.alpha_grid(small_model, 5, widen=0.5)
    with pytest.raises(ValueError, match=r"= \(1, 2\)"):
        pf.alpha_posterior(small_model, [0.1], [[0.0, 0.0, 0.0]])


def test_lowrank_loglik_equals_scipy():
    from scipy.stats import multivariate_normal

    from phasefilter._core.linalg import lowrank_loglik_batched

    rng = np.random.default_rng(8)
    G = rng.normal(size=(4, 30, 6))
    r = rng.uniform(0.01, 0.5, 30)
    res = rng.normal(size=(4, 30))
    got = lowrank_loglik_batched(res, G, r)
    for a in range(4):
        expected = multivariate_normal(np.zeros(30), G[a] @ G[a].T + np.diag(r)).logpdf(res[a])
        assert got[a] == pytest.approx(expected, abs=1e-8)


def _rest_then_trial(task, delay, seed, step=2):
    """A trial whose clock starts ``delay`` s before the movement, the person at rest."""
    from phasefilter.sim.observe import MOCAP_NOISE
    from phasefilter.sim.synthetic import toy_trial

    rng = np.random.default_rng(seed)
    trial = toy_trial(task, rng)
    dt = float(trial.t[1] - trial.t[0])
    t_rest = np.arange(0.0, delay - 1e-9, dt)
    t = np.concatenate([t_rest, delay + trial.t])[::step]
    y = np.concatenate([np.repeat(trial.human[:1], t_rest.size, axis=0), trial.human])[::step]
    phase = np.concatenate([np.zeros(t_rest.size), trial.t / trial.duration])[::step]
    return t, y + rng.normal(0.0, MOCAP_NOISE, y.shape), phase, trial


@pytest.mark.parametrize(("tau", "slot_nodes"), [(0.0, 9), (0.3, 9), (0.0, 4), (0.3, 4)])
def test_latent_onset_without_pruning_is_the_grid_over_shifted_clocks(library, tau, slot_nodes):
    """Each onset slot is the onset-free grid run on the clock ``t - t_0``; the waiting
    hypothesis is that grid with the onset never reached; the prior masses are the
    lattice's change-point prior and sum to one.

    With coarse late slots (``slot_nodes`` < 9) a slot still coarse holds exactly the full
    slot's Gaussians at its few nodes, each with the prior mass of its nearest nodes, and a
    refined slot is exactly the full slot (it was replayed from its seed).
    """
    from phasefilter.inference import GridBank
    from phasefilter.inference.grid.slots import coarse_log_prior, coarse_nodes

    models = tuple(replace(library[n], noise_time=tau) for n in library.names)
    t, y, _, _ = _rest_then_trial("plate_handover", 0.25, seed=3, step=3)
    t, y = t[:14], y[:14].copy()  # 0.78 s: slots at 0, 0.1, ..., 0.7
    y[4, 1] = np.nan
    step, mean, aligned = 0.1, 0.8, 0.4
    opts = {"n_alpha": 9, "gate": 0.0, "prune": np.inf}
    grid = GridBank(
        models, onset_step=step, onset_mean=mean, aligned=aligned, slot_nodes=slot_nodes, **opts
    )
    plain = GridBank(models, onset_step=0.0, **opts)
    state = grid.init()
    for tj, yj in zip(t, y, strict=True):
        state = grid.update(state, tj, yj)
    hyp, A = state.hypotheses, 9
    log_h, log_stay = np.log(-np.expm1(-step / mean)), -step / mean
    n_slots = 8
    nodes = coarse_nodes(A, slot_nodes)
    coarse_prior = coarse_log_prior(plain.log_prior, nodes)
    sizes = np.bincount(np.unique(hyp.slot, return_inverse=True)[1])
    if slot_nodes >= A:
        assert hyp.size == len(models) * (n_slots * A + 1)
    else:
        assert (sizes == nodes.size).sum() >= len(models)  # late slots still coarse
    for k in range(len(models)):
        rows = np.flatnonzero(hyp.task == k)
        np.testing.assert_allclose(special.logsumexp(hyp.log_mass[rows]), 0.0, atol=1e-12)
        for m, t0 in enumerate([*(step * np.arange(n_slots)), None]):
            ref = plain.init()
            shift = 1e6 if t0 is None else t0  # never started: the phase stays at 0
            for tj, yj in zip(t, y, strict=True):
                ref = plain.update(ref, tj - shift, yj)
            if t0 is None:
                ours = rows[hyp.node[rows] < 0]
                theirs = np.array([k * A])  # every node of a resting grid is alike
                mass = np.log1p(-aligned) + (n_slots - 1) * log_stay
            else:
                ours = rows[(hyp.node[rows] >= 0) & np.isclose(hyp.onset[rows], t0)]
                ours = ours[np.argsort(hyp.node[ours])]
                theirs = k * A + hyp.node[ours]
                onset_mass = (
                    np.log(aligned) if m == 0 else (np.log1p(-aligned) + (m - 1) * log_stay + log_h)
                )
                full = ours.size == A
                assert full or (m > 0 and np.array_equal(hyp.node[ours], nodes))
                mass = onset_mass + (plain.log_prior[k] if full else coarse_prior[k])
            np.testing.assert_allclose(state.loglik[ours], ref.loglik[theirs], atol=1e-9)
            np.testing.assert_allclose(state.mean[ours], ref.mean[theirs], atol=1e-9)
            np.testing.assert_allclose(state.cov[ours], ref.cov[theirs], atol=1e-9)
            if tau:
                np.testing.assert_allclose(state.timing[ours], ref.timing[theirs], atol=1e-9)
            np.testing.assert_allclose(hyp.log_mass[ours], mass, atol=1e-12)
    # the task evidence is the prior-weighted sum over every (onset, alpha)
    joint = state.loglik + hyp.log_mass
    expected = [special.logsumexp(joint[hyp.task == k]) for k in range(len(models))]
    np.testing.assert_allclose(grid.log_evidence(state), expected, atol=1e-9)


@pytest.mark.parametrize(
    ("delay", "seed"),
    [
        (0.35, 1),
        (0.73, 2),
        (1.5, 3),
        (2.6, 4),
    ],
)
def test_a_stream_started_at_rest_finds_its_onset(library, delay, seed):
    """The clock starts before the movement: the onset is found within a lattice step and
    a half (two samples where it lies near a lattice point), the task is right and the
    phase within three of its stds; the onset-free grid is more than three stds off."""
    from phasefilter.inference.grid.onsets import DEFAULT_STEP

    task = "screw_handover"
    t, y, phase, trial = _rest_then_trial(task, delay, seed)
    dt = float(t[1] - t[0])
    online = pf.OnlineFilter(library, "grid", onset_step=DEFAULT_STEP)
    aligned = pf.OnlineFilter(library, "grid", onset_step=0.0)
    stop = int(np.searchsorted(t, delay + 0.6 * trial.duration))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the onset-free grid sees a slow person
        for tj, yj in zip(t[:stop], y[:stop], strict=True):
            belief = online.update(tj, yj)
            wrong = aligned.update(tj, yj)
    onsets, prob = online.estimator.onset_posterior(online.state, belief.index(task))
    assert np.isfinite(onsets).all()  # nobody waits any more
    step = online.estimator.onset_prior.step
    error = abs(float(prob @ onsets) - delay)
    off_lattice = abs(delay / step - round(delay / step)) * step
    assert error <= (2 * dt if off_lattice <= dt else 1.5 * step)
    assert belief.task == task
    z, truth = belief.phase(task=task), phase[stop - 1]
    assert abs(z.value - truth) <= 3.0 * z.std
    other = wrong.phase(task=task)
    assert abs(other.value - truth) / other.std > abs(z.value - truth) / z.std


def test_a_refined_slot_is_exactly_the_full_slot(library):
    """Rest, then a movement: the slots near the true onset are refined, and every refined
    slot equals the one a grid of full slots holds (no pruning, so both keep the same onsets);
    the latest onsets stay coarse."""
    from phasefilter.inference import GridBank

    t, y, _, _ = _rest_then_trial("screw_handover", 0.8, seed=5, step=2)
    t, y = t[t < 2.0], y[t < 2.0]
    opts = {"onset_step": 0.1, "gate": 0.0, "prune": np.inf}
    coarse, full = (
        GridBank(tuple(library[n] for n in library.names), **opts),
        GridBank(tuple(library[n] for n in library.names), slot_nodes=100, **opts),
    )
    a, b = coarse.init(), full.init()
    for tj, yj in zip(t, y, strict=True):
        a, b = coarse.update(a, tj, yj), full.update(b, tj, yj)
    k = library.names.index("screw_handover")
    slot_size = {}
    for s in np.unique(a.hypotheses.slot):
        slot_size[s] = int((a.hypotheses.slot == s).sum())
    refined = [
        s
        for s, n in slot_size.items()
        if n == coarse.n_alpha and a.hypotheses.onset[np.flatnonzero(a.hypotheses.slot == s)[0]] > 0
    ]
    assert refined and any(n < coarse.n_alpha and n > 1 for n in slot_size.values())
    onsets_refined = set()
    for s in refined:
        ours = np.flatnonzero(a.hypotheses.slot == s)
        ours = ours[np.argsort(a.hypotheses.node[ours])]
        task, onset = a.hypotheses.task[ours[0]], a.hypotheses.onset[ours[0]]
        onsets_refined.add((int(task), round(float(onset), 3)))
        hb = b.hypotheses
        theirs = np.flatnonzero((hb.task == task) & np.isclose(hb.onset, onset) & (hb.node >= 0))
        theirs = theirs[np.argsort(hb.node[theirs])]
        np.testing.assert_allclose(a.loglik[ours], b.loglik[theirs], atol=1e-9)
        if a.timing is not None:
            np.testing.assert_allclose(a.timing[ours], b.timing[theirs], atol=1e-9)
        np.testing.assert_allclose(a.mean[ours], b.mean[theirs], atol=1e-9)
        np.testing.assert_allclose(a.cov[ours], b.cov[theirs], atol=1e-9)
        np.testing.assert_allclose(a.hypotheses.log_mass[ours], hb.log_mass[theirs], atol=1e-12)
    # the movement began at 0.8 s: the true task's slots there were refined
    assert {(k, 0.7), (k, 0.8)} & onsets_refined or {(k, 0.9)} & onsets_refined
    # and the beliefs agree closely (the coarse slots left hold little mass)
    pa, pb = coarse.phase_map(a, k), full.phase_map(b, k)
    (za, sa), (zb, sb) = pa.phase(float(t[-1])), pb.phase(float(t[-1]))
    assert abs(za - zb) < 0.25 * sb and sa == pytest.approx(sb, rel=0.25)


def test_the_latent_grids_prediction_map_stays_small_and_faithful(library):
    """With onset slots the refined timing map has its hypotheses interleaved in rate; the
    prediction's compression groups by hypothesis first (it used to keep 352 of 1341
    components, 17 ms per robot-mean prediction), and the robot mean over the compressed
    map stays within 1 % of the prior's spread of the full map's."""
    from phasefilter._core.linalg import mixture_robot_mean
    from phasefilter.inference.grid.posterior import PREDICTION_COMPONENTS

    task = "screw_handover"
    t, y, _, trial = _rest_then_trial(task, 0.6, seed=4, step=2)
    online = pf.OnlineFilter(library, "grid")
    for tj, yj in zip(t[t < 1.6], y[t < 1.6], strict=True):
        online.update(tj, yj)
    est, state, k = online.estimator, online.state, library.names.index(task)
    full, labels = est.phase_map(state, k), est._full_map(state, k)[1]
    pm, _ = est._prediction_map(state, k, True)
    assert full.n_components > 10 * pm.n_components
    assert pm.n_components <= PREDICTION_COMPONENTS + np.unique(labels).size
    t_query = np.linspace(0.0, float(t[-1]), 60)
    model = library[task]
    blocks = model.robot_mean_given_human(state.mean[labels])
    exact = mixture_robot_mean(
        full.weights,
        est.basis,
        full.component_phases(t_query),
        blocks.reshape(labels.size, model.n_robot, model.n_basis),
    )
    spread = np.sqrt(np.diagonal(model.cov)).max()
    np.testing.assert_allclose(est.robot_mean(state, k, t_query), exact, atol=0.01 * spread)


def test_slots_replayed_together_equal_each_replayed_alone(library):
    """The stacked replay (one update per sample for all the slots refined at once) does per
    row what a slot's replay alone does: seeds of three tasks, spawned at different samples."""
    from phasefilter.inference import GridBank
    from phasefilter.inference.grid.slots import replay

    t, y, _, _ = _rest_then_trial("plate_handover", 1.0, seed=3, step=2)
    bank = GridBank(tuple(library[n] for n in library.names), onset_step=0.1, prune=np.inf)
    state = bank.init()
    for tj, yj in zip(t[t < 0.9], y[t < 0.9], strict=True):
        state = bank.update(state, tj, yj)
    log = state.replay
    seeds = sorted(log.seeds.values(), key=lambda s: s.first)
    assert len({s.task for s in seeds}) == 3 and len({s.first for s in seeds}) > 3
    args = (log.samples, bank.basis, bank._rates, bank._noise, bank._noise_time)
    together = replay(seeds, *args)
    alone = [replay([s], *args) for s in seeds]
    for got, parts in zip(together, zip(*alone, strict=True), strict=True):
        np.testing.assert_allclose(got, np.concatenate(parts), rtol=1e-13, atol=1e-13)
    with pytest.raises(ValueError, match="sorted by their first sample"):
        replay(seeds[::-1], *args)


def test_a_long_rest_keeps_a_bounded_replay_log(library):
    """A minute at rest at 50 Hz: the coarse slots' seeds and the samples kept for their
    replay stay bounded (old onsets are ruled out or evicted)."""
    from phasefilter.inference.grid.onsets import MAX_SLOTS

    t, y, _, _ = _rest_then_trial("plate_handover", 60.0, seed=9, step=1)
    online = pf.OnlineFilter(library, "grid")
    kept, seeds = [], []
    for tj, yj in zip(t[t < 60.0], y[t < 60.0], strict=True):
        online.update(tj, yj)
        kept.append(len(online.state.replay.samples))
        seeds.append(len(online.state.replay.seeds))
    # measured: 61 samples (1.2 s), 27 seeds; bounds: 4 s, per task 8 slots kept + 1 spawned
    assert max(kept) <= 200 and max(seeds) <= len(library.names) * (MAX_SLOTS + 1)
    assert np.isfinite(online.belief.log_probabilities).all()


def test_the_hypothesis_count_stays_bounded_at_rest_and_shrinks_in_motion(library):
    from phasefilter.inference.grid.onsets import DEFAULT_STEP, MAX_SLOTS, MAX_SPAWN

    t, y, _, trial = _rest_then_trial("hold_screwdriver", 5.0, seed=8, step=3)
    online = pf.OnlineFilter(library, "grid", onset_step=DEFAULT_STEP)
    A, K = online.estimator.n_alpha, len(library.names)
    counts = []
    for tj, yj in zip(t, y, strict=True):
        online.update(tj, yj)
        counts.append(online.state.loglik.size)
        # the kept slots and the one this sample spawned (ranked at the next sample)
        assert counts[-1] <= K * ((MAX_SLOTS + 1) * A + 1)
        assert np.isfinite(online.state.loglik).all()
    assert max(counts) > K * A  # the onsets were hypotheses
    assert counts[-1] <= max(counts) // 2  # and the movement settled most of them
    # a one-hour gap spawns a bounded number of slots and stays finite
    belief = online.update(t[-1] + 3600.0, y[-1])
    assert online.state.loglik.size <= K * ((MAX_SLOTS + MAX_SPAWN) * A + 1)
    assert np.isfinite(belief.log_probabilities).all()


def test_latent_onset_tracks_a_person_slower_than_every_demo(library):
    """1.5x slower than every demo, clock at the onset: tracked within 3 stds, one warning.

    (Before the log-spaced grid and the kept onset-0 slot it read a later onset at a
    demonstrated speed: phase 0.84 +- 0.008 against 0.73.)
    """
    from phasefilter.inference.grid.onsets import DEFAULT_STEP
    from phasefilter.sim.synthetic import toy_trial

    name = "plate_handover"
    model = library[name]
    rng = np.random.default_rng(5)
    demo = toy_trial(name, rng, duration=max(model.info["durations"]) * 1.5)
    online = pf.OnlineFilter(library, "grid", onset_step=DEFAULT_STEP)
    stop = int(0.75 * demo.n_steps)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for t, y in zip(demo.t[:stop:2], demo.human[:stop:2], strict=True):
            belief = online.update(t, y + rng.normal(0.0, 0.005, 3))
    z = belief.phase(task=name)
    assert abs(z.value - demo.t[stop - 1] / demo.duration) <= 3.0 * z.std
    slower = [w for w in caught if "slower than every demonstration" in str(w.message)]
    assert len(slower) == 1


@pytest.mark.parametrize("seed", range(4))
def test_onset_slot_ids_stay_unique_for_a_slow_person(library, seed):
    """A slot id names one task's slot at one onset. A person 1.5x slower than every demo
    keeps late onset slots alive, so a coarse slot may be refined in the same update that
    spawns new ones: the new slots once took the refined slot's id (2 of these 4 streams),
    the next refinement then dropped another task's rows with it, and the belief raised."""
    from phasefilter.inference import GridBank
    from phasefilter.sim.observe import MOCAP_NOISE
    from phasefilter.sim.synthetic import toy_trial

    task = "plate_handover"
    rng = np.random.default_rng(seed)
    trial = toy_trial(task, rng, duration=1.5 * max(library[task].info["durations"]))
    t, y = trial.t[::2], trial.human[::2] + rng.normal(0.0, MOCAP_NOISE, (trial.t[::2].size, 3))
    grid = GridBank(tuple(library[n] for n in library.names))
    state = grid.init()
    for tj, yj in zip(t, y, strict=True):
        state = grid.update(state, tj, yj)
        hyp = state.hypotheses
        for s in np.unique(hyp.slot):
            rows = hyp.slot == s
            assert np.unique(hyp.task[rows]).size == 1 and np.unique(hyp.onset[rows]).size == 1
        assert np.bincount(hyp.task, minlength=grid.n_tasks).min() > 0
    assert np.isfinite(grid.log_evidence(state)).all()


@pytest.mark.parametrize("seed", range(3))
def test_a_slow_person_on_an_early_clock_keeps_the_true_onset(library, seed):
    """1.6x slower than every demo, the clock started 1 s before the movement, every 3rd
    sample: tracked within 3 stds at 30 / 60 / 90 % of the movement, with the warning.

    The slow start looks like rest for a second, so every later onset fits a nat or two
    better than the true one. With 8 onset slots a task (now 16), the true onset was evicted
    before the movement told them apart, and the grid read a later, faster movement
    (on one such stream: alpha 0.680 +- 0.004 for a true 0.607, the phase at its clamp with
    a std of 1e-16 while the truth was 0.993).
    """
    from phasefilter.sim.synthetic import toy_trial

    name = "plate_handover"
    rng = np.random.default_rng(seed)
    duration = 1.6 * max(library[name].info["durations"])
    trial = toy_trial(name, rng, duration=duration)
    rest = np.arange(50) * 0.02
    t = np.concatenate([rest, 1.0 + trial.t])[::3]
    y = np.concatenate([np.repeat(trial.human[:1], rest.size, 0), trial.human])[::3]
    y = y + rng.normal(0.0, 0.005, y.shape)
    online = pf.OnlineFilter(library, "grid")
    checks = iter((0.3, 0.6, 0.9))
    check, z_scores = next(checks), []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for tj, yj in zip(t, y, strict=True):
            belief = online.update(tj, yj)
            truth = (tj - 1.0) / duration
            if truth >= check:
                z = belief.phase(task=name)
                assert z.std > 1e-3
                z_scores.append((z.value - truth) / z.std)
                check = next(checks, np.inf)
    assert len(z_scores) == 3 and np.abs(z_scores).max() <= 3.0, z_scores
    assert any("slower than every demonstration" in str(w.message) for w in caught)


def test_every_slot_refined_at_once_leaves_no_main_rows_and_still_updates():
    """A dropped frame mid-movement, then the evidence turns every surviving slot to full.

    The plan then keeps no main rows (all the hypotheses are replayed slots); the update
    must take the sample in the replayed ones alone. This seeded streaming session (library
    defaults) reaches that plan two samples after the drop.
    """
    from experiments._common import toy_library
    from experiments.harness.sessions import streaming_session

    library = toy_library()
    rng = np.random.default_rng(1004)
    session, z_true = streaming_session(library.names[1004 % len(library)], rng, True)
    y = session.y.copy()
    y[23] = np.nan
    online = pf.OnlineFilter(library, "grid")
    emptied = False
    for tj, yj in zip(session.t, y, strict=True):
        plan = online.estimator._plan(online.state, tj)
        emptied |= plan.refined != [] and plan.rows is not None and plan.rows.size == 0
        belief = online.update(tj, yj)
        assert np.isfinite(list(belief.probabilities.values())).all()
    assert emptied
    name = session.metadata["task"]
    assert abs(belief.phase(task=name).value - z_true[-1]) < 0.05
