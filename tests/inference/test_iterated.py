"""The iterated measurement update: the posterior mode where one linearisation fails."""

import numpy as np

import phasefilter as pf
from phasefilter._kernels import structured_update
from phasefilter.inference import iterated
from phasefilter.inference.kalman import N_PHASE_STATES, KalmanBank, observation_model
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


def _far_behind(library, phase_std):
    """A filter at phase 0.15 (std ``phase_std``) and a sample of the mean movement at 0.35."""
    model = library["hold_screwdriver"]
    bank = KalmanBank((model,))
    state = bank.init()
    state.mean[0, 0] = 0.15
    state.cov[0, 0, 0] = phase_std**2
    y = observation_model(bank.basis, np.r_[0.35, state.mean[0, 1:]][None], np.ones(3, bool))[0]
    return bank, state, y[0]


def test_the_iterated_mean_is_the_mode_of_the_exact_posterior(library):
    """Far from its linearisation point the plain update misses the mode; the iterated one
    meets the mode's condition ``s - s0 = P0 J(s)^T R^-1 (y - h(s))`` (the gradient of the
    negative log posterior with the exact ``h``, times P0)."""
    bank, state, y = _far_behind(library, 0.1)
    mean, cov, (dofs, offsets, noise, rows) = _one_update(bank, state, y)
    it_mean, it_cov = iterated.iterated_update(
        bank.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows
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


def test_a_step_the_linearisation_describes_is_the_plain_update(library):
    """A sample near the prediction: no iteration, the plain EKF's arrays returned as they are."""
    bank, state, _ = _far_behind(library, 0.01)
    y = observation_model(bank.basis, state.mean, np.ones(3, bool))[0][0] + 0.002
    mean, cov, (dofs, offsets, noise, rows) = _one_update(bank, state, y)
    it_mean, it_cov = iterated.iterated_update(
        bank.basis, state.mean, state.cov, mean, cov, y, dofs, offsets, noise, rows
    )
    assert it_mean is mean and it_cov is cov


def test_the_kalman_filter_follows_people_far_faster_than_every_demo(library, monkeypatch):
    """1.6x faster than the fastest demo, every 2nd sample, 4 seeded people: each within 3
    stds at 25 / 50 / 75 %, no sample gated out. With one linearisation per update
    (``TOLERANCE = inf``) a sample could throw the phase far ahead, and the gate then kept
    out the samples after it as implausible (see :mod:`phasefilter.inference.iterated`)."""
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
