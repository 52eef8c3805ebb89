"""The compiled bank update equals the numpy reference (and the dense Kalman step)."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core import kernels as _kernels
from phasefilter._core.linalg import kalman_update
from phasefilter.inference import estimator_names

pytest.importorskip("numba")


def _problem(rng, B, P, N, L, dofs):
    n = L + P * N
    A = rng.normal(size=(B, n, n + 3))
    cov = A @ np.swapaxes(A, 1, 2) / n
    mean = rng.normal(size=(B, n))
    lead = rng.normal(size=(B, len(dofs), L))
    psi = rng.random((B, N))
    offsets = L + np.asarray(dofs) * N
    residual = rng.normal(size=(B, len(dofs)))
    r_diag = rng.uniform(0.01, 0.1, size=(B, len(dofs)))
    return mean, cov, lead, psi, offsets, residual, r_diag


@pytest.mark.parametrize(
    ("L", "dofs"), [(0, [0]), (0, [0, 2]), (0, [0, 1, 2]), (2, [1]), (2, [0, 1, 2])]
)
def test_kernel_equals_reference(L, dofs):
    assert _kernels.kernel_available()
    rng = np.random.default_rng(len(dofs) + 10 * L)
    args = _problem(rng, B=7, P=3, N=6, L=L, dofs=dofs)
    got = _kernels.structured_update(*args)
    want = _kernels.reference_update(*args)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))
    cov = got[1]
    np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))  # exactly symmetric
    # and each Gaussian equals the plain dense Kalman step with its rows
    mean, cov0, lead, psi, offsets, residual, r_diag = args
    H = _kernels.structured_rows(lead, psi, offsets, mean.shape[1])
    for b in range(mean.shape[0]):
        y = residual[b] + H[b] @ mean[b]
        m, c, ll = kalman_update(mean[b], cov0[b], H[b], y, r_diag[b])
        np.testing.assert_allclose(got[0][b], m, atol=1e-10)
        np.testing.assert_allclose(got[1][b], c, atol=1e-10)
        assert got[2][b] == pytest.approx(ll, abs=1e-10)


@pytest.mark.parametrize("L", [0, 2])
def test_gathered_rows_equal_the_update_of_a_gathered_copy(L):
    rng = np.random.default_rng(6 + L)
    mean, cov, lead, psi, offsets, residual, r_diag = _problem(rng, 5, 3, 4, L, [0, 2])
    source = np.array([4, 0, 0, 2])  # drops rows 1 and 3, copies row 0
    rows = (lead[: source.size], psi[: source.size], offsets)
    rest = (residual[: source.size], r_diag[: source.size])
    d2, d2_ref = np.empty(source.size), np.empty(source.size)
    got = _kernels.structured_update(mean, cov, *rows, *rest, d2=d2, source=source)
    want = _kernels.structured_update(mean[source], cov[source], *rows, *rest, d2=d2_ref)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(d2, d2_ref)
    ref = _kernels.reference_update(mean, cov, *rows, *rest, source=source)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))
    with pytest.raises(ValueError, match="source rows"):
        _kernels.structured_update(mean, cov, *rows, *rest, source=np.array([0, 1, 2, 5]))


def test_kernel_writes_into_the_buffers_and_leaves_the_input():
    rng = np.random.default_rng(4)
    args = _problem(rng, B=4, P=2, N=5, L=0, dofs=[1])
    before = [a.copy() for a in args]
    out = (np.empty_like(args[0]), np.empty_like(args[1]))
    mean, cov, _ = _kernels.structured_update(*args, out=out)
    assert mean is out[0] and cov is out[1]
    for a, b in zip(args, before, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_degenerate_innovation_is_the_reference_error():
    rng = np.random.default_rng(5)
    mean, cov, lead, psi, offsets, residual, r_diag = _problem(rng, 2, 2, 4, 0, [0])
    with pytest.raises(ValueError, match="not positive definite"):
        _kernels.structured_update(
            mean, np.zeros_like(cov), lead, psi, offsets, residual, np.zeros_like(r_diag)
        )


@pytest.mark.parametrize("method", estimator_names())
def test_filters_with_and_without_the_kernel_agree(library, toy_data, method, monkeypatch):
    demo = toy_data["screw_handover"][2]
    session = pf.Session(demo.t[::3], demo.human[::3])
    fast = pf.filter_session(library, session, method)
    monkeypatch.setattr(_kernels, "_compiled", lambda: None)
    slow = pf.filter_session(library, session, method)
    np.testing.assert_allclose(fast.log_probabilities, slow.log_probabilities, atol=1e-9)
    np.testing.assert_allclose(fast.filtered_mean, slow.filtered_mean, atol=1e-9)
    np.testing.assert_allclose(fast.filtered_cov, slow.filtered_cov, atol=1e-10)


@pytest.mark.parametrize(("n_basis", "width"), [(20, None), (5, 0.3), (40, 1e-4)])
def test_the_compiled_bases_equal_the_softmax(n_basis, width):
    """The compiled bases are the numpy softmax's to rounding, at phases inside, outside and
    far outside [0, 1] (``outside="extend"``: no clamping), rows summing to one."""
    assert _kernels._compiled_basis() is not None
    rng = np.random.default_rng(n_basis)
    z = np.concatenate([rng.uniform(-0.5, 1.5, 500), [-1e3, 0.0, 1.0, 1e3, 0.5]])
    basis = pf.GaussianBasis(n_basis, width, outside="extend")
    ours = _kernels.normalised_gaussians(z, basis.centres, basis.width)
    reference = _kernels.reference_basis(z, basis.centres, basis.width)
    np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ours.sum(axis=1), 1.0, atol=1e-12)
    # the basis object uses it, for any shape of phases
    grid = z[:500].reshape(20, 25)
    np.testing.assert_allclose(basis(grid), reference[:500].reshape(20, 25, n_basis), atol=1e-15)


def test_the_compiled_bases_of_a_phase_beyond_any_range_are_the_end_basis():
    """Where the softmax overflows (NaN), the compiled bases are the nearest end's alone."""
    basis = pf.GaussianBasis(20, outside="extend")
    psi = _kernels.normalised_gaussians(np.array([-1e300, 1e300]), basis.centres, basis.width)
    np.testing.assert_array_equal(psi, np.eye(20)[[0, -1]])


def test_the_compiled_bases_leave_unevenly_spaced_centres_to_the_softmax():
    """The compiled bases step from centre to centre by a constant factor, which holds for
    equally spaced centres only; others get the numpy softmax."""
    z = np.linspace(-0.2, 1.2, 57)
    centres = np.array([0.0, 0.1, 0.15, 0.5, 0.9, 1.0])
    ours = _kernels.normalised_gaussians(z, centres, 0.01)
    np.testing.assert_allclose(ours, _kernels.reference_basis(z, centres, 0.01), rtol=1e-12)


@pytest.mark.parametrize("outside", ["clamp", "extend"])
@pytest.mark.parametrize("order", [3, 5])
def test_the_compiled_timing_robot_mean_equals_the_numpy_form(outside, order):
    """The compiled pass (per component its scaled bases and one product) against the numpy
    composition (Gauss-Hermite nodes, conditioned means, bases, one product), including a
    diagonal timing covariance (its own eigenvector branch), a rank-one one (a known phase:
    the pseudo-inverse's other branch) and phases beyond both ends."""
    from phasefilter.inference.timing_forecast import _compiled, timing_robot_mean

    assert _compiled() is not None
    rng = np.random.default_rng(order + (outside == "clamp"))
    C, N, R = 6, 8, 3
    basis = pf.GaussianBasis(N, outside=outside)
    A = rng.normal(size=(C, 2, 2)) * [0.05, 0.2]
    cov = A @ np.swapaxes(A, 1, 2) + 1e-6 * np.eye(2)
    cov[1] = np.diag([0.002, 0.03])  # diagonal
    cov[2] = np.outer([0.0, 1.0], [0.0, 1.0]) * 0.04  # known phase, uncertain rate
    mean = np.column_stack([rng.uniform(-0.2, 1.1, C), rng.normal(-1.0, 0.3, C)])
    mean_r = rng.normal(size=(C, R * N))
    cross_r = rng.normal(size=(C, 2, R * N)) * 0.01
    weights = rng.random(C)
    weights /= weights.sum()
    times = [np.sort(rng.uniform(0.0, 6.0, n_t)) for n_t in (1, 3, 17, 150)]
    # equally spaced: the bases step in time (compiled), slow and fast, across both ends
    times += [np.linspace(0.0, 6.0, 150), 1.3 + 0.01 * np.arange(400), np.linspace(-3, 9, 7)]
    for t in times:
        n_t = t.size
        args = (weights, mean, cov, mean_r, cross_r, 1.5, t, basis, order)
        want = timing_robot_mean(*args, compiled=False)
        for got in (timing_robot_mean(*args, compiled=True), timing_robot_mean(*args)):
            assert got.shape == (n_t, R)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize(
    ("P", "dofs"), [(3, [1]), (3, [0, 2]), (3, [0, 1, 2]), (5, [0, 1, 2, 3, 4])]
)
def test_the_fused_mixture_step_equals_its_three_steps_to_the_bit(P, dofs, monkeypatch):
    """Time update, Kalman update and tempering in one pass = the three kernels in turn."""
    from phasefilter.inference.kalman.bank import time_update
    from phasefilter.inference.mixture import step as _step
    from phasefilter.model.correlation import temper_timing

    rng = np.random.default_rng(len(dofs))
    B = 9
    mean, cov, lead, psi, offsets, residual, r_diag = _problem(rng, B, P, 6, 2, dofs)
    mean[:, 1] = rng.normal(-1.0, 0.3, B)  # log rates
    dt = np.where(np.arange(B) % 3 == 0, 0.0, 0.01)  # some held at rest
    q = rng.uniform(0.0, 0.5, B)
    cap = np.where(np.arange(B) % 4 == 1, 0.5 * cov[:, 1, 1], 10.0 * cov[:, 1, 1])  # some capped
    weight = np.where(np.arange(B) % 2 == 0, 1.0, rng.uniform(0.05, 0.9, B))
    from phasefilter.inference.kalman.iterated import linearisation_errors
    from phasefilter.model.basis import GaussianBasis

    basis = GaussianBasis(6)
    predicted = _step.predicted_means(mean, dt)
    got = _step.predict_and_update(
        basis, mean, predicted, cov, dt, q, cap, lead, psi, offsets, residual, r_diag, weight
    )
    want_mean, prior_cov = time_update(mean, cov, q, cap, dt)
    np.testing.assert_array_equal(predicted, want_mean)
    d2 = np.empty(B)
    m, c, ll = _kernels.structured_update(
        predicted, prior_cov, lead, psi, offsets, residual, r_diag, d2=d2
    )
    np.testing.assert_array_equal(got.plain_mean, m)
    errors = linearisation_errors(basis, predicted, m, lead, psi, np.array(dofs), offsets, r_diag)
    np.testing.assert_array_equal(got.errors, errors)
    temper_timing(predicted, prior_cov, m, c, weight)
    for a, b in ((got.mean, m), (got.cov, c), (got.loglik, ll), (got.d2, d2)):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(got.mean, got.plain_mean)  # the tempering did something
    rows = np.array([4, 1])
    np.testing.assert_array_equal(
        _step.predicted_rows(mean, cov, q, cap, dt, rows), prior_cov[rows]
    )
    # a spawn's rows held apart (the old stack and the new rows) read as the joined stack
    split = (cov[:6], cov[6:])
    apart = _step.predict_and_update(
        basis, mean, predicted, split, dt, q, cap, lead, psi, offsets, residual, r_diag, weight
    )
    for a, b in zip(
        (apart.mean, apart.cov, apart.loglik, apart.d2, apart.errors),
        (got.mean, got.cov, got.loglik, got.d2, got.errors),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    rows = np.array([7, 2, 6, 5])  # both sides of the split
    np.testing.assert_array_equal(
        _step.predicted_rows(mean, split, q, cap, dt, rows), prior_cov[rows]
    )
    # the numpy path (no numba) agrees to rounding
    monkeypatch.setattr(_step, "_compiled_step", lambda: None)
    ref = _step.predict_and_update(
        basis, mean, _step.predicted_means(mean, dt), split, dt, q, cap, lead, psi, offsets,
        residual, r_diag, weight,
    )  # fmt: skip
    for a, b in zip(
        (ref.mean, ref.cov, ref.plain_mean, ref.loglik, ref.d2, ref.errors),
        (got.mean, got.cov, got.plain_mean, got.loglik, got.d2, got.errors),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10 * max(1.0, np.abs(b).max()))


@pytest.mark.parametrize("outside", ["clamp", "extend"])
@pytest.mark.parametrize("dofs", [[0], [1, 2], [0, 1, 2]])
def test_compiled_observation_rows_equal_the_numpy_form(outside, dofs, monkeypatch):
    from phasefilter.inference.kalman import iterated
    from phasefilter.model.basis import GaussianBasis

    basis = GaussianBasis(12, outside=outside)
    rng = np.random.default_rng(len(dofs))
    mean = rng.normal(size=(40, 2 + 3 * 12))
    mean[:, 0] = rng.uniform(-0.3, 1.3, 40)  # phases inside and outside [0, 1]
    dofs = np.array(dofs)
    got = iterated.observation_rows(basis, mean, dofs)
    monkeypatch.setattr(_kernels, "compiled_observation_rows", lambda: None)
    want = iterated.observation_rows(basis, mean, dofs)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.any(got[1][:, :, 0] == 0.0) == (outside == "clamp")  # flat outside [0, 1]
