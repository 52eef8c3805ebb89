"""The iterated extended Kalman smoother: against gtsam's MAP and a dense linear posterior."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import smoother as sm
from phasefilter.inference.smoother.iterated import IteratedSmoother
from phasefilter.sim.synthetic import toy_trial
from phasefilter.testing.references import linearised_smoother_posterior


def _session(library, name, seed, n=45, every=2, spikes=()):
    rng = np.random.default_rng(seed)
    trial = toy_trial(name, rng)
    t = trial.t[: n * every : every]
    y = trial.human[: n * every : every] + rng.normal(0.0, 0.005, (t.size, 3))
    y[rng.random(y.shape) < 0.15] = np.nan
    for j in spikes:
        y[j] = 1000.0
    return pf.Session(t, y)


@pytest.mark.parametrize("seed", [0, 1])
def test_iterated_smoother_reaches_the_gtsam_map_posterior_and_evidence(library, seed):
    gtsam = pytest.importorskip("gtsam")
    name = library.names[seed]
    session = _session(library, name, seed)
    forward = pf.filter_session(library, session, "kalman")
    batch = sm.smooth(library, forward, tasks="all")
    iterated = sm.smooth(library, forward, "iterated", tasks="all")
    assert batch.task == iterated.task == name
    for task in library.names:
        a, b = batch.tasks[task], iterated.tasks[task]
        if task == name:  # the MAP of the true task: a well-posed optimum
            np.testing.assert_allclose(b.state_mean[:, 0], a.state_mean[:, 0], atol=2e-3)
            np.testing.assert_allclose(
                np.sqrt(b.state_cov[:, 0, 0]), np.sqrt(a.state_cov[:, 0, 0]), rtol=0.02
            )
            np.testing.assert_allclose(b.weights_mean, a.weights_mean, atol=2e-3)
            assert b.log_evidence == pytest.approx(a.log_evidence, abs=0.05)
        else:  # wrong tasks: either may stop in another local optimum; both far below
            best = iterated.tasks[name].log_evidence
            assert max(a.log_evidence, b.log_evidence) < best - 10.0
    # the cost it minimises is the graph's error, robust terms included
    k = library.index(name)
    problem = sm.make_problem(library[name], session.t, session.y)
    start = forward.timing_path(k, library[name].duration)
    solver = IteratedSmoother(problem, start, problem.eps_of(forward.final_human_weights(k)))
    graph = sm.build_graph(problem, "variable", start, forward.final_human_weights(k))
    w_key, x_key, _ = sm.graph_keys()
    values = gtsam.Values()
    b = iterated.tasks[name]
    eps = problem.eps_of(b.weights_mean)
    values.insert(w_key, eps)
    for i, x in enumerate(b.state_mean):
        values.insert(x_key(i), x)
    assert solver.cost(b.state_mean, eps) == pytest.approx(graph.graph.error(values), rel=1e-10)


def test_a_gauss_newton_step_equals_the_dense_linearised_posterior(library):
    """Kalman filter + RTS of the linearised model == the dense least-squares posterior."""
    name = library.names[2]
    session = _session(library, name, 4, n=20)
    t, y = session.t, session.y
    problem = sm.make_problem(library[name], t, y)
    forward = pf.filter_session(pf.TaskLibrary({name: library[name]}), session, "kalman")
    states = forward.timing_path(0, library[name].duration)
    eps = problem.eps_of(forward.final_human_weights(0))
    solver = IteratedSmoother(problem, states, eps)
    new_states, new_eps, _, (state_cov, cross, cov_eps) = solver.step(states, eps, True)
    n, r = t.size, problem.rank
    eps_path = np.broadcast_to(eps, (n, r))
    mean, cov = linearised_smoother_posterior(problem, states, eps_path, states, solver.whitener)

    def x(i):
        return r + 2 * i

    np.testing.assert_allclose(new_eps, mean[:r], atol=1e-8)
    np.testing.assert_allclose(new_states, mean[r:].reshape(n, 2), atol=1e-8)
    np.testing.assert_allclose(cov_eps, cov[:r, :r], atol=1e-9)
    for i in range(n):
        idx = np.arange(x(i), x(i) + 2)
        np.testing.assert_allclose(state_cov[i], cov[np.ix_(idx, idx)], atol=1e-9)
        np.testing.assert_allclose(cross[i], cov[np.ix_(idx, np.arange(r))], atol=1e-9)


def test_a_spike_counts_as_a_sample_not_seen(library):
    name = library.names[1]
    clean = _session(library, name, 6)
    spiked = _session(library, name, 6, spikes=(20,))
    blind_y = clean.y.copy()
    blind_y[20] = np.nan
    blind = pf.Session(clean.t, blind_y)
    got = sm.smooth(library, spiked, "iterated", tasks=[name]).tasks[name]
    want = sm.smooth(library, blind, "iterated", tasks=[name]).tasks[name]
    np.testing.assert_allclose(got.state_mean[:, 0], want.state_mean[:, 0], atol=1e-3)
    assert np.isfinite(got.log_evidence)


def test_iterated_smoothing_needs_no_gtsam(library, monkeypatch):
    monkeypatch.setitem(sys.modules, "gtsam", None)  # import gtsam now raises ImportError
    name = library.names[0]
    session = _session(library, name, 8)
    result = sm.smooth(library, session, "iterated")
    assert result.task == name and result.method == "iterated"
    z = result.phase(session.t, task=name)
    assert np.all(np.isfinite(z.value)) and np.all(z.std > 0)
    with pytest.raises(ImportError, match="gtsam"):
        sm.smooth(library, session)


def test_iterated_refuses_constant_timing(library):
    session = _session(library, library.names[0], 9)
    with pytest.raises(ValueError, match="timing='variable' with method='iterated'"):
        sm.smooth(library, session, "iterated", timing="constant")
