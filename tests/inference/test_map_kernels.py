"""The compiled timing maps of the grid equal their numpy reference."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core import map_kernels as _map_kernels
from phasefilter.inference.grid.posterior import PREDICTION_COMPONENTS
from phasefilter.model import phase_map
from phasefilter.sim.observe import MOCAP_NOISE
from phasefilter.sim.synthetic import toy_trial

pytest.importorskip("numba")


def _states(library, options, seed, slower=1.0, rest=1.0):
    """Every second state of a stream that starts ``rest`` s at rest, at ``slower`` x the
    toy tasks' usual durations (a person slower than every demo piles on the grid's edge)."""
    rng = np.random.default_rng(seed)
    trial = toy_trial("screw_handover", rng)
    dt = float(trial.t[1] - trial.t[0])
    t_rest = np.arange(0.0, rest - 1e-9, dt)
    t = np.concatenate([t_rest, rest + slower * trial.t])[::3]
    y = np.concatenate([np.repeat(trial.human[:1], t_rest.size, axis=0), trial.human])[::3]
    y = y + rng.normal(0.0, MOCAP_NOISE, y.shape)
    online = pf.OnlineFilter(library, "grid", **options)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the slow person warns
        for j, (tj, yj) in enumerate(zip(t, y, strict=True)):
            online.update(tj, yj)
            if j % 2 == 0:
                out.append(online.state)
    return online.estimator, out


@pytest.mark.parametrize(
    ("options", "slower", "rest"),
    [
        ({}, 1.0, 1.0),  # latent onset: waiting, coarse and refined slots
        ({}, 1.8, 0.4),  # slower than every demo: the posterior piles on the grid's edge
        ({"onset_step": 0.0}, 1.0, 0.0),  # the paper's clock: one slot, no shifts
        ({"reach": 2.0}, 1.0, 0.5),  # tail nodes under a heavy-tailed prior
    ],
)
def test_the_compiled_grid_map_equals_the_numpy_one(library, options, slower, rest):
    """Per state and task: the same components (count, rows, order) with the same offsets,
    rates and weights to rounding; and the compression of the map is the numpy one's."""
    est, states = _states(library, options, seed=5, slower=slower, rest=rest)
    assert _map_kernels.compiled_grid_map() is not None
    mirrored = 0
    for state in states:
        for k in range(est.n_tasks):
            fast, rows = est._build_map(state, k)
            slow, rows_ref = est._reference_map(state, k)
            np.testing.assert_array_equal(rows, rows_ref)
            for a, b in ((fast.offsets, slow.offsets), (fast.rates, slow.rates)):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(fast.weights, slow.weights, rtol=1e-9, atol=1e-15)
            alpha = slow.rates * slow.duration
            mirrored += int((alpha > est.alphas[k].max() + 1e-12).sum())
            mirrored += int((alpha < est.alphas[k].min() - 1e-12).sum())
    if slower > 1.0:
        assert mirrored > 0  # the edge case was exercised


def test_the_compiled_compression_equals_numpys(library, monkeypatch):
    """Groups, their means and heaviest members: the same, with and without labels."""
    est, states = _states(library, {}, seed=8)
    maps = [est._build_map(state, k) for state in states[::3] for k in range(est.n_tasks)]
    got = [full.compressed(PREDICTION_COMPONENTS, labels) for full, labels in maps]
    got += [full.compressed(PREDICTION_COMPONENTS) for full, _ in maps]
    monkeypatch.setattr(phase_map, "compiled_compression", lambda: None)
    want = [full.compressed(PREDICTION_COMPONENTS, labels) for full, labels in maps]
    want += [full.compressed(PREDICTION_COMPONENTS) for full, _ in maps]
    pairs = zip(got, maps * 2, strict=True)
    assert any(pm.n_components < full.n_components for (pm, _), (full, _) in pairs)
    for (a, ha), (b, hb) in zip(got, want, strict=True):
        np.testing.assert_array_equal(ha, hb)
        for x, y in ((a.offsets, b.offsets), (a.rates, b.rates), (a.weights, b.weights)):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-15)
    # a map of alphas only (no duration) merges its alphas the same way
    alphas = np.linspace(0.5, 2.0, 300)
    weights = np.exp(-((alphas - 1.2) ** 2) / 0.02)
    pm = pf.PhaseMap(np.zeros(300), np.zeros(300), weights / weights.sum(), None, alphas=alphas)
    b, hb = pm.compressed(PREDICTION_COMPONENTS)
    monkeypatch.undo()
    a, ha = pm.compressed(PREDICTION_COMPONENTS)
    np.testing.assert_array_equal(ha, hb)
    np.testing.assert_allclose(a.alphas, b.alphas, rtol=1e-14)


def test_the_compiled_label_order_check_equals_numpys(monkeypatch):
    rng = np.random.default_rng(4)
    cases = []
    for _ in range(50):
        labels = np.sort(rng.integers(0, 6, 60))
        key = rng.integers(0, 8, 60).astype(float)
        sorted_key = key[np.lexsort((key, labels))]
        cases += [(key, labels), (sorted_key, labels), (sorted_key, labels[::-1].copy())]
    got = [phase_map._label_order(key, labels) for key, labels in cases]
    monkeypatch.setattr(phase_map, "compiled_label_order", lambda: None)
    for (key, labels), order in zip(cases, got, strict=True):
        np.testing.assert_array_equal(order, phase_map._label_order(key, labels))
        np.testing.assert_array_equal(order, np.lexsort((key, labels)))


@pytest.mark.parametrize(
    "density",
    [
        [0.0, -5.0, -300.0, -31.0, -32.0, -40.0, -41.0],  # a tail parabola would overshoot
        [0.0, -40.0, -90.0, -150.0, -220.0],  # piled on the lower edge
        [-220.0, -150.0, -90.0, -40.0, 0.0],  # piled on the upper edge
        [-3.0, -1.0, -0.5, -2.0, -6.0, -7.0],  # an ordinary peak
        [-1.0, -0.2],  # two nodes: a line
        [-0.4],  # one node
    ],
)
@pytest.mark.parametrize("floor", [False, True])
def test_the_compiled_refinement_of_one_slot_is_grid_components(density, floor):
    """One slot, onset at the clock's start (no shifts): the kernel's components are
    :func:`grid_components`' sub-points, weights and nodes, including the far-tail clamp,
    the edge mirroring and nodes clamped to one alpha (the grid's floor)."""
    density = np.array(density)
    n = density.size
    alphas = np.linspace(0.6, 1.8, n)
    if floor and n > 2:
        alphas[:2] = alphas[0]  # two nodes at the floor: the first counts
    kernel = _map_kernels.compiled_grid_map()
    idx = np.arange(n)
    offsets, rates, weights, labels = kernel(
        idx,
        np.zeros(n, np.intp),
        idx,
        density,
        np.zeros(n),
        np.zeros(n),
        alphas,
        np.zeros(n),
        0.0,
        np.zeros(1),
        2.0,
        phase_map.DEFAULT_SUBDIVISIONS,
        phase_map.EDGE_PILE,
        float(np.log(phase_map.PRUNE_WEIGHT)),
    )
    alpha, want, node = phase_map.grid_components(alphas, density)
    np.testing.assert_allclose(rates * 2.0, alpha, rtol=1e-14)
    np.testing.assert_allclose(weights, want, rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(labels, node)
    assert (offsets == 0.0).all()


def test_the_map_kernels_compile_one_signature_each(library):
    """The warm-up and every later call use the same argument types, so a robot command
    never waits for a compilation: after a stream with predictions (read-only state arrays
    among the inputs) each kernel holds the one signature the warm-up compiled."""
    from phasefilter._core import map_jit as _map_jit

    _map_kernels.warm_up_maps()
    est, states = _states(library, {}, seed=2)
    for state in states[::4]:
        est.robot_mean(state, 0, np.array([float(state.t) + 0.02]))
        est.phase_map(state, 1).compressed(PREDICTION_COMPONENTS)
    kernels = (
        _map_jit.grid_map,
        _map_jit.grid_prediction_map,
        _map_jit.compression,
        _map_jit.label_ordered,
    )
    for kernel in kernels:
        assert len(kernel.signatures) == 1, kernel.signatures


def test_without_numba_the_grid_predicts_the_same(library, monkeypatch):
    """With the map kernels switched off (numba missing, or ``PHASEFILTER_KERNELS=numpy``)
    the grid's beliefs and robot commands are the compiled ones, to rounding."""
    est, states = _states(library, {}, seed=9)
    t_query = np.linspace(0.0, 4.0, 25)

    def read():
        out = []
        for state in states[::5]:
            for k in range(est.n_tasks):
                est._maps.clear()
                pm = est.phase_map(state, k)
                out.append(np.concatenate([pm.phase(t_query)[0], pm.phase(t_query)[1]]))
                out.append(est.robot_mean(state, k, t_query).ravel())
        return out

    fast = read()
    monkeypatch.setattr(_map_kernels, "_jit", lambda: None)
    assert _map_kernels.compiled_grid_map() is None
    for a, b in zip(fast, read(), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("max_components", "labels", "error", "match"),
    [
        (0, None, ValueError, "max_components >= 1"),
        (2.5, None, TypeError, "max_components as an integer"),
        (4, np.zeros(7, np.intp), ValueError, "labels as 40 integers"),
        (4, np.zeros(40), ValueError, "labels as 40 integers"),
    ],
)
def test_a_compression_refuses_bad_arguments(max_components, labels, error, match):
    """Labels of another length would index past the map in the compiled compression."""
    pm = pf.PhaseMap(np.zeros(40), np.linspace(0.2, 0.5, 40), np.full(40, 1 / 40), 3.0)
    with pytest.raises(error, match=match):
        pm.compressed(max_components, labels)


def test_a_robot_commands_fused_map_is_the_full_maps_compression(library):
    """Right after a sample a command compresses the map in the same compiled call that
    builds it; once the belief has built the full map, the command compresses that one.
    Both give the same components: rows, offsets and rates bitwise, weights to 1e-14."""
    est, states = _states(library, {}, seed=12)
    checked = 0
    for state in states[::2]:
        for k in range(est.n_tasks):
            est._maps.clear()
            fused, rows = est._prediction_map(state, k, True)
            est._full_map(state, k)  # the belief's map, now memoised
            memo, rows_memo = est._prediction_map(state, k, True)
            np.testing.assert_array_equal(rows, rows_memo)
            for a, b in ((fused.offsets, memo.offsets), (fused.rates, memo.rates)):
                np.testing.assert_array_equal(a, b)
            # normalised by a sequential sum there, numpy's pairwise one here
            np.testing.assert_allclose(fused.weights, memo.weights, rtol=1e-14, atol=0.0)
            checked += fused.n_components < est._full_map(state, k)[0].n_components
    assert checked > 0  # the compression itself was compared, not only small maps


def test_the_kernels_insertion_order_is_numpys_stable_argsort():
    from phasefilter._core import map_jit as _map_jit

    rng = np.random.default_rng(1)
    for key in (rng.integers(0, 5, 40), np.sort(rng.integers(0, 9, 60)), np.arange(7)[::-1]):
        key = key.astype(np.int64)
        np.testing.assert_array_equal(_map_jit.stable_order(key), np.argsort(key, kind="stable"))
