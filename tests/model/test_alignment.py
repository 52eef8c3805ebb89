"""Phase-aligned learning: recovers known warps, never lowers the training likelihood."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import phasefilter as pf
from phasefilter.model.alignment import SmoothWarp, TimingProfile, apply_warp, demo_log_likelihood
from phasefilter.sim.synthetic import warped_demos


@pytest.fixture(scope="module")
def warped():
    return warped_demos(np.random.default_rng(0), n_demos=24)


def _same_gauge(demos, true_phases):
    """The generating phases composed with the inverse of their mean warp (the fit's gauge)."""
    grid = np.linspace(0.0, 1.0, 401)
    mean = np.mean(
        [np.interp(grid, d.phase, z) for d, z in zip(demos, true_phases, strict=True)], axis=0
    )
    return [np.interp(z, mean, grid) for z in true_phases]


def test_alignment_recovers_the_generating_warps(warped):
    demos, true_phases = warped
    model = pf.InteractionProMP.fit(demos, phase="aligned", obs_noise=0.0)
    knots = np.array(model.info["alignment"]["knots"])
    est = [apply_warp(k, d.phase) for k, d in zip(knots, demos, strict=True)]
    truth = _same_gauge(demos, true_phases)
    rmse = np.sqrt(np.mean(np.concatenate([(e - z) ** 2 for e, z in zip(est, truth, strict=True)])))
    linear = np.sqrt(
        np.mean(np.concatenate([(d.phase - z) ** 2 for d, z in zip(demos, truth, strict=True)]))
    )
    print(f"phase RMSE aligned {rmse:.4f}, linear {linear:.4f}")
    assert rmse <= 0.02
    assert rmse < 0.5 * linear


def test_training_likelihood_never_decreases_and_phases_stay_monotone(warped, toy_data):
    for demos in (warped[0], toy_data["plate_handover"]):
        model = pf.InteractionProMP.fit(demos, phase="aligned")
        report = model.info["alignment"]
        ll = np.array(report["log_likelihood"])
        assert (np.diff(ll) >= 0).all(), ll
        for k in report["knots"]:
            k = np.asarray(k)
            assert k[0] == 0.0 and k[-1] == 1.0 and (np.diff(k) > 0).all()


def test_aligned_model_is_sharper_than_the_linear_one(warped):
    demos, _ = warped
    linear = pf.InteractionProMP.fit(demos, obs_noise=0.0)
    aligned = pf.InteractionProMP.fit(demos, phase="aligned", obs_noise=0.0)
    z = np.linspace(0, 1, 50)
    var_lin = linear.predict_phase(z).var[:, :3].mean()
    var_al = aligned.predict_phase(z).var[:, :3].mean()
    assert var_al < 0.5 * var_lin


def test_no_iteration_is_the_linear_fit(toy_data):
    demos = toy_data["screw_handover"]
    a = pf.InteractionProMP.fit(demos, phase="aligned", align={"max_iter": 0}, obs_noise=0.01)
    b = pf.InteractionProMP.fit(demos, obs_noise=0.01)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-12)
    assert a.info["alignment"]["n_iter"] == 0


def test_given_phases_equal_the_linear_fit(toy_data):
    demos = toy_data["screw_handover"]
    a = pf.InteractionProMP.fit(demos, phases=[d.phase for d in demos], obs_noise=0.01)
    b = pf.InteractionProMP.fit(demos, obs_noise=0.01)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    assert a.info["phase"] == "given"


def test_demo_likelihood_equals_scipy(small_model):
    rng = np.random.default_rng(3)
    model = small_model
    z = np.sort(rng.uniform(0, 1, 9))
    psi = model.basis(z)
    dofs = rng.normal(size=(9, model.n_dofs))
    got = demo_log_likelihood(psi, dofs, model.mean, model.cov, model.noise_var + 0.01)
    Psi = np.kron(np.eye(model.n_dofs), psi)  # rows (dof, step)
    cov = Psi @ model.cov @ Psi.T + np.diag(np.repeat(model.noise_var + 0.01, 9))
    want = stats.multivariate_normal(Psi @ model.mean, cov).logpdf(dofs.T.reshape(-1))
    assert got == pytest.approx(want, abs=1e-8)


def test_warp_is_monotone_onto_the_unit_interval_and_its_jacobian_is_right():
    rng = np.random.default_rng(1)
    warp = SmoothWarp(8)
    theta, tau, eps = rng.normal(size=8), np.linspace(0, 1, 33), 1e-6
    z = warp(theta, tau)
    assert z[0] == 0.0 and z[-1] == pytest.approx(1.0) and (np.diff(z) > 0).all()
    np.testing.assert_allclose(warp(np.full(8, 0.7), tau), tau, atol=1e-12)  # identity
    numeric = np.stack(
        [(warp(theta + eps * e, tau) - warp(theta - eps * e, tau)) / (2 * eps) for e in np.eye(8)],
        axis=1,
    )
    np.testing.assert_allclose(warp.jacobian(theta, tau), numeric, atol=1e-7)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"phase": "dtw"}, "phase to be one of"),
        ({"phases": [np.zeros(3)]}, "phases as a sequence of"),
        ({"align": {"n_knots": 1}}, "n_knots"),
        ({"obs_noise": "guess"}, "obs_noise 'auto' or a float"),
    ],
)
def test_bad_alignment_arguments(toy_data, kwargs, match):
    kwargs.setdefault("phase", "aligned")
    with pytest.raises(ValueError, match=match):
        pf.InteractionProMP.fit(toy_data["plate_handover"], **kwargs)


def test_learnt_timing_profile_reproduces_the_generating_speed_profile(warped):
    """Mean and spread of log phase speed by phase, and the log-rate diffusion, vs truth."""
    demos, true_phases = warped
    grid = np.linspace(0.0, 1.0, 51)
    truth = _same_gauge(demos, true_phases)
    tables = np.array([np.interp(grid, d.phase, z) for d, z in zip(demos, truth, strict=True)])
    want = TimingProfile.from_warps(tables, np.array([d.duration for d in demos]))
    model = pf.InteractionProMP.fit(demos, phase="aligned", obs_noise=0.0)
    got = model.info["timing"]
    np.testing.assert_allclose(got["log_speed_mean"], want.log_speed_mean, atol=0.02)
    np.testing.assert_allclose(got["log_speed_std"], want.log_speed_std, rtol=0.25, atol=0.01)
    assert got["rate_noise"] == pytest.approx(want.rate_noise, rel=0.3)
    # the Kalman filter takes it with rate_noise="learnt"
    bank = pf.inference.KalmanBank((model,), rate_noise="learnt")
    assert bank.rate_noise[0] == pytest.approx(got["rate_noise"])
