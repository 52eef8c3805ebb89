"""The iterated measurement update: the posterior mode where one linearisation fails."""

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core.kernels import structured_update
from phasefilter.inference.kalman import iterated
from phasefilter.inference.kalman.bank import N_PHASE_STATES, KalmanBank, observation_model
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial


def _one_update(bank, state, y):
    """The plain update of ``state`` with ``y`` (all observed) and its inputs."""
    dofs = np.arange(y.size)
    rows = iterated.observation_rows(bank.basis, state.mean, dofs)
    h, lead, psi = rows
    offsets = N_PHASE_STATES + dofs * bank.basis.n_basis
    noise = bank.noise_var[:, dofs]
    mean, cov, _ = structured_update(
        state.mean, state.cov, lead, psi, offsets, y[None, :] - h, noise
    )
    return mean, cov, (dofs, offsets, noise, rows)


def _far_behind(library, phase_std, copies=1):
    """A filter at phase 0.15 (std ``phase_std``) and a sample of the mean movement at 0.35
    (``copies``: a bank of that many equal filters)."""
    model = library["hold_screwdriver"]
    bank = KalmanBank((model,) * copies)
    state = bank.init()
    state.mean[:, 0] = 0.15
    state.cov[:, 0, 0] = phase_std**2
    y = observation_model(bank.basis, np.r_[0.35, state.mean[0, 1:]][None], np.ones(3, bool))[0]
    return bank, state, y[0]


def test_the_iterated_mean_is_the_mode_of_the_exact_posterior(library):
    """Far from its linearisation point the plain update misses the mode; the iterated one
    meets the mode's condition ``s - s0 = P0 J(s)^T R^-1 (y - h(s))`` (the gradient of the
    negative log posterior with the exact ``h``, times P0)."""
    bank, state, y = _far_behind(library, 0.1)
    mean, cov, (dofs, offsets, noise, rows) = _one_update(bank, state, y)
    it_mean, it_cov = iterated.iterated_update(
        bank.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows, np.zeros(1)
    )
    x0, p0, r_inv = state.mean[0], state.cov[0], 1.0 / noise[0]

    def mode_gap(x):
        h, jac = observation_model(bank.basis, x[None], np.ones(3, bool))
        return (x - x0) - p0 @ jac[0].T @ (r_inv * (y - h[0]))

    plain_gap, iterated_gap = np.abs(mode_gap(mean[0])).max(), np.abs(mode_gap(it_mean[0])).max()
    assert plain_gap > 1e-2  # the linearisation failed here
    assert iterated_gap < 1e-6 * plain_gap
    assert abs(it_mean[0, 0] - 0.35) < abs(mean[0, 0] - 0.35)
    assert np.allclose(it_cov[0], it_cov[0].T) and np.linalg.eigvalsh(it_cov[0]).min() > 0


@pytest.mark.parametrize("outside", ["clamp", "extend"])
def test_the_compiled_check_equals_the_numpy_form(outside, monkeypatch):
    """Random states and steps (phases also outside [0, 1], two of three DoFs observed):
    the compiled sums equal ``sum_d e_d^2 / noise_d`` of :func:`linearisation_error`."""
    rng = np.random.default_rng(3)
    basis = pf.GaussianBasis(20, outside=outside)
    n, n_state = 7, N_PHASE_STATES + 3 * basis.n_basis
    prior = rng.normal(0.0, 0.5, (n, n_state))
    prior[:, 0] = rng.uniform(-0.3, 1.3, n)
    mean = prior + rng.normal(0.0, 0.2, (n, n_state))
    dofs = np.array([0, 2])
    offsets = N_PHASE_STATES + dofs * basis.n_basis
    _, lead, psi = iterated.observation_rows(basis, prior, dofs)
    noise = rng.uniform(1e-4, 1e-2, (n, dofs.size))
    compiled = iterated.linearisation_errors(basis, prior, mean, lead, psi, dofs, offsets, noise)
    numpy_form = iterated.linearisation_error(basis, prior, mean, lead, psi, dofs) ** 2 / noise
    assert compiled.shape == (n,) and compiled.min() >= 0 and (compiled > 1).sum() >= 3
    np.testing.assert_allclose(compiled, numpy_form.sum(1), rtol=1e-12)
    monkeypatch.setenv("PHASEFILTER_KERNELS", "numpy")  # no numba: the numpy form itself
    again = iterated.linearisation_errors(basis, prior, mean, lead, psi, dofs, offsets, noise)
    np.testing.assert_allclose(again, numpy_form.sum(1), rtol=1e-15)


def test_a_step_the_linearisation_describes_is_the_plain_update(library):
    """A sample near the prediction: no iteration, the plain EKF's arrays returned as they are."""
    bank, state, _ = _far_behind(library, 0.01)
    y = observation_model(bank.basis, state.mean, np.ones(3, bool))[0][0] + 0.002
    mean, cov, (dofs, offsets, noise, rows) = _one_update(bank, state, y)
    it_mean, it_cov = iterated.iterated_update(
        bank.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows, np.zeros(1)
    )
    assert it_mean is mean and it_cov is cov


def test_a_filter_without_posterior_weight_keeps_its_plain_update(library):
    """Two copies of the failing filter: the one with share 1 - 1e-5 is iterated, the one
    with share 1e-5 (below ``MIN_SHARE``) keeps the plain update's state exactly."""
    bank, state, y = _far_behind(library, 0.1, copies=2)
    mean, cov, (dofs, offsets, noise, rows) = _one_update(bank, state, y)
    np.testing.assert_array_equal(mean[0], mean[1])
    log_weight = np.array([0.0, np.log(1e-5)])
    it_mean, it_cov = iterated.iterated_update(
        bank.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows, log_weight
    )
    assert abs(it_mean[0, 0] - mean[0, 0]) > 1e-2  # the heavy copy moved to its mode
    np.testing.assert_array_equal(it_mean[1], mean[1])
    np.testing.assert_array_equal(it_cov[1], cov[1])


def test_the_kalman_filter_follows_people_far_faster_than_every_demo(library, monkeypatch):
    """1.6x faster than the fastest demo, every 2nd sample, 4 seeded people: each within 3
    stds at 25 / 50 / 75 %, no sample gated out. With one linearisation per update
    (``TOLERANCE = inf``) a sample could throw the phase far ahead, and the gate then kept
    out the samples after it as implausible (see :mod:`phasefilter.inference.kalman.iterated`)."""
    name = "hold_screwdriver"
    streams = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        trial = toy_trial(name, rng, duration=min(library[name].info["durations"]) / 1.6)
        steps = np.arange(0, trial.n_steps, 2)
        ys = trial.human[steps] + rng.normal(0.0, MOCAP_NOISE, (steps.size, 3))
        streams.append((trial, steps, ys))

    def worst(trial, steps, ys):
        """Largest |z-score| of the three checks, and the samples gated out."""
        online = pf.OnlineFilter(library, "kalman")
        out, checks = [], iter((0.25, 0.5, 0.75))
        check = next(checks)
        for j, y in zip(steps, ys, strict=True):
            belief = online.update(trial.t[j], y)
            truth = trial.t[j] / trial.duration
            if truth >= check:
                z = belief.phase(task=name)
                out.append((z.value - truth) / z.std)
                check = next(checks, np.inf)
        assert len(out) == 3
        return np.abs(out).max(), online.state.n_outliers

    for stream in streams:
        z, gated = worst(*stream)
        assert z <= 3.0 and gated == 0, (z, gated)
    monkeypatch.setattr(iterated, "TOLERANCE", np.inf)
    plain = [worst(*stream) for stream in streams]
    assert any(z > 3.0 or gated > 0 for z, gated in plain), plain  # the failure guarded against


def test_a_two_cycle_at_the_start_pose_kink_stops_at_the_better_iterate(toy_data, monkeypatch):
    """A trial's first sample at the start pose: the steps of the mixture's components
    bounce between a phase at 0 and one below it, where the bases hold the start pose. The
    iteration stops at the cycle (not after MAX_ITERATIONS full updates) and keeps, per
    filter, an iterate at least as probable as every one it visited."""
    calls, seen, visited = [], [], []

    def counting(*args, **kwargs):
        out = structured_update(*args, **kwargs)
        visited.append(out[0])
        return out

    original = iterated.iterate

    def exact_cost(basis, x0, p0, x, y, dofs, noise):  # -log posterior, a dense solve each
        h = iterated.observation_rows(basis, x, dofs)[0]
        d = x - x0
        prior = np.einsum("bn,bn->b", d, np.linalg.solve(p0, d[..., None])[..., 0])
        return 0.5 * (((y[dofs] - h) ** 2 / noise).sum(axis=1) + prior)

    def recording(basis, x0, p0, x, y, dofs, offsets, noise, rows):
        visited.clear()
        visited.append(x)
        out = original(basis, x0, p0, x, y, dofs, offsets, noise, rows)
        calls.append(len(visited) - 1)
        cost = np.array([exact_cost(basis, x0, p0, v, y, dofs, noise) for v in visited])
        seen.append((exact_cost(basis, x0, p0, out[0], y, dofs, noise), cost.min(axis=0)))
        return out

    monkeypatch.setattr(iterated, "structured_update", counting)
    from phasefilter.inference.mixture import bank as mixture_bank

    monkeypatch.setattr(mixture_bank, "iterate", recording)
    library = pf.TaskLibrary.fit(toy_data, obs_noise=MOCAP_NOISE, trim_onset=True)  # as served
    trial = toy_trial("plate_handover", np.random.default_rng(2), rate_hz=100.0)
    online = pf.OnlineFilter(library)
    online.update(trial.t[0], trial.human[0])
    assert calls and max(calls) < iterated.MAX_ITERATIONS - 1  # stopped at the cycle
    for got, best in seen:
        np.testing.assert_array_less(got, best + 1e-9 * np.abs(best) + 1e-9)
