"""Gauss-Hermite timing nodes and the conditioning on them, one Gaussian or a stack."""

from __future__ import annotations

import numpy as np
import pytest

from phasefilter._core.quadrature import (
    condition_on_nodes,
    gauss_hermite_points,
    gauss_hermite_weights,
    pinv_symmetric,
)


def _joint_gaussians(rng, n_stack, n_w=6):
    """``n_stack`` random joint Gaussians over (z, log zdot, w), split into their blocks."""
    a = rng.normal(size=(n_stack, 2 + n_w, 2 + n_w))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2 + n_w)
    mean = rng.normal(size=(n_stack, 2 + n_w))
    return mean[:, :2], cov[:, :2, :2], mean[:, 2:], cov[:, 2:, 2:], cov[:, :2, 2:]


@pytest.mark.parametrize("order", [2, 3, 5])
def test_the_nodes_reproduce_the_gaussians_first_two_moments(order):
    mean_s, cov_s, *_ = _joint_gaussians(np.random.default_rng(order), 1)
    nodes = gauss_hermite_points(mean_s[0], cov_s[0], order)
    w = gauss_hermite_weights(order)
    assert nodes.shape == (order**2, 2) and w.sum() == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(w @ nodes, mean_s[0], atol=1e-12)
    dev = nodes - mean_s[0]
    np.testing.assert_allclose((w[:, None] * dev).T @ dev, cov_s[0], atol=1e-12)


def test_a_stack_of_gaussians_gives_each_ones_nodes_and_conditionals():
    mean_s, cov_s, mean_w, cov_w, cross = _joint_gaussians(np.random.default_rng(1), 4)
    cov_s[2] = np.diag([0.0, 0.3])  # a known phase: singular, as at a known onset
    cross[2, 0] = 0.0
    nodes = gauss_hermite_points(mean_s, cov_s, 3)
    means, covs = condition_on_nodes(mean_w, cov_w, mean_s, cov_s, cross, nodes)
    assert nodes.shape == (4, 9, 2) and means.shape == (4, 9, 6) and covs.shape == (4, 6, 6)
    for c in range(4):
        one = gauss_hermite_points(mean_s[c], cov_s[c], 3)
        np.testing.assert_allclose(nodes[c], one, atol=1e-12)
        m, s = condition_on_nodes(mean_w[c], cov_w[c], mean_s[c], cov_s[c], cross[c], one)
        np.testing.assert_allclose(means[c], m, atol=1e-12)
        np.testing.assert_allclose(covs[c], s, atol=1e-12)
        # the conditional of a joint Gaussian, written out
        gain = cross[c].T @ np.linalg.pinv(cov_s[c])
        np.testing.assert_allclose(m, mean_w[c] + (one - mean_s[c]) @ gain.T, atol=1e-10)
        np.testing.assert_allclose(s, cov_w[c] - gain @ cross[c], atol=1e-10)


def test_the_closed_form_pseudo_inverse_of_timing_covariances_equals_numpys():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(200, 2, 3))
    cov = a @ np.swapaxes(a, -1, -2)
    cov[:, 0, 0] *= rng.uniform(1e-6, 1e6, 200)  # phase and log-rate variances far apart
    v = rng.normal(size=(50, 2))
    rank_one = np.einsum("bi,bj->bij", v, v)  # a known phase or rate
    cases = [cov, rank_one, np.diag([0.0, 0.3])[None], np.zeros((2, 2, 2))]
    for c in cases:
        ref = np.linalg.pinv(c, hermitian=True)
        scale = np.maximum(np.abs(ref).max(axis=(-2, -1), keepdims=True), 1e-300)
        assert np.max(np.abs(pinv_symmetric(c) - ref) / scale) < 1e-12
        # one matrix at a time (computed in floats) equals the stacked form
        for one, stacked in zip(c, pinv_symmetric(c), strict=True):
            np.testing.assert_allclose(pinv_symmetric(one), stacked, rtol=1e-14, atol=0.0)
    # other sizes go to numpy, stacked or not
    m = rng.normal(size=(3, 3))
    np.testing.assert_allclose(pinv_symmetric(m @ m.T), np.linalg.pinv(m @ m.T), atol=1e-10)
    assert pinv_symmetric(cov[0]).shape == (2, 2)


def test_the_mixture_robot_mean_is_the_weighted_sum_of_the_components_means():
    from phasefilter import GaussianBasis
    from phasefilter._core.linalg import mixture_robot_mean

    rng = np.random.default_rng(5)
    basis = GaussianBasis(8)
    C, n_t, n_robot = 6, 11, 3
    phases = rng.uniform(-0.2, 1.2, (C, n_t))
    weights = rng.dirichlet(np.ones(C))
    blocks = rng.normal(size=(C, n_robot, 8))
    expected = sum(weights[c] * basis(phases[c]) @ blocks[c].T for c in range(C))
    np.testing.assert_allclose(
        mixture_robot_mean(weights, basis, phases, blocks), expected, atol=1e-12
    )


def test_the_compressions_linear_orderings_equal_the_sorts_they_replace():
    from phasefilter.model.phase_map import _first_heaviest, _label_order

    rng = np.random.default_rng(3)
    for presorted in (True, False):
        labels = np.sort(rng.integers(0, 12, 400)) if presorted else rng.integers(0, 12, 400)
        key = rng.integers(0, 30, 400).astype(float)  # ties, as the onset shifts' copies
        if presorted:
            key = key[np.lexsort((key, labels))]
        np.testing.assert_array_equal(_label_order(key, labels), np.lexsort((key, labels)))
        group = np.sort(rng.integers(0, 40, 400))
        group = np.unique(group, return_inverse=True)[1]
        w = rng.integers(0, 5, 400).astype(float)  # ties: the first of equals wins
        by_weight = np.lexsort((-w, group))
        first = np.concatenate([[True], np.diff(group[by_weight]) != 0])
        np.testing.assert_array_equal(_first_heaviest(w, group), by_weight[first])
