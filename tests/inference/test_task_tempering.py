"""Task evidence tempered for correlated residuals (``temper_tasks``, SPEC 9)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import estimator_names
from phasefilter.model.correlation import EvidenceCount, evidence_power, timing_weight
from phasefilter.model.phase_map import log_normalize

TAU = 0.05  # s: at 50 Hz a weight of 0.2 a sample


@pytest.fixture(scope="module")
def correlated(library) -> pf.TaskLibrary:
    """The toy library with a task evidence correlation time of ``TAU``."""
    return pf.TaskLibrary(
        {n: replace(library[n], info={**library[n].info, "task_time": TAU}) for n in library.names}
    )


def uneven_stream(rng):
    """A plate handover's first 60 % at uneven intervals, one sample all NaN, one glitch."""
    trial = pf.sim.synthetic.toy_trial("plate_handover", rng)
    idx = np.sort(rng.choice(int(0.6 * trial.n_steps), 25, replace=False))
    y = trial.human[idx] + rng.normal(0.0, 0.003, (idx.size, 3))
    y[7] = np.nan  # time moves, nothing is seen
    y[12] = 100.0 * np.abs(y[12]).max()  # a glitch the gate keeps out
    return trial.t[idx], y


def test_the_count_is_the_mean_weight_of_the_intervals():
    rng = np.random.default_rng(0)
    dt = rng.uniform(0.005, 0.1, 9)
    count = EvidenceCount()
    assert count.power == 1.0
    count = count.after(np.inf, TAU)
    assert count.power == 1.0  # one sample: all of its evidence
    for d in dt:
        count = count.after(d, TAU)
    weights = [timing_weight(d, np.array([TAU]))[0] for d in dt]
    assert count.n == 10 and count.power == pytest.approx(np.mean(weights), rel=1e-12)
    assert EvidenceCount(5, 1.0).after(0.02, 0.0).power == pytest.approx(0.4)  # n - 1 = 4
    # the batch form: in any order, samples with nothing observed left out
    t = np.concatenate([[0.0], np.cumsum(dt)])
    observed = np.ones((t.size + 1, 2), bool)
    observed[-1] = False
    shuffled = rng.permutation(t.size + 1)
    t_all = np.append(t, 0.33)
    power = evidence_power(t_all[shuffled], observed[shuffled], TAU)
    assert power == pytest.approx(count.power, rel=1e-12)
    assert evidence_power(t_all, observed, 0.0) == 1.0


@pytest.mark.parametrize("method", estimator_names())
def test_tempered_task_probabilities_are_the_scores_to_the_stream_power(correlated, method):
    """Per sample: the probabilities are softmax(power * untempered scores + prior), the
    power from the times of the samples taken; the timing is untouched."""
    t, y = uneven_stream(np.random.default_rng(4))
    plain = pf.OnlineFilter(correlated, method, temper_tasks=False)
    tempered = pf.OnlineFilter(correlated, method)  # the default tempers
    count, t_seen, powers = EvidenceCount(), -np.inf, []
    for tj, yj in zip(t, y, strict=True):
        gated = tempered.state.n_outliers
        a, b = plain.update(tj, yj), tempered.update(tj, yj)
        if not np.isnan(yj).all() and tempered.state.n_outliers == gated:  # a sample taken
            count, t_seen = count.after(tj - t_seen, TAU), tj
        powers.append(count.power)
        scores = plain.estimator.task_scores(plain.state)
        expected = log_normalize(count.power * scores + correlated.log_prior)
        np.testing.assert_allclose(b.log_probabilities, expected, atol=1e-9)
        for name in correlated.names:
            assert b.phase(task=name) == a.phase(task=name)
    assert tempered.state.n_outliers == 1  # the glitch was gated, and not counted
    assert tempered.state.evidence.n == len(t) - 2
    assert 0.3 < powers[-1] < 0.9  # 25 samples over ~1.5 s: intervals of ~3 frames
    # the tempered belief is less sure, and of the same task
    assert b.task == a.task
    wrong = np.arange(len(correlated.names)) != b.index()
    assert (b.log_probabilities[wrong] > a.log_probabilities[wrong]).all()


def test_the_recursive_grid_equals_batch_recognition_tempered(correlated):
    """``onset_step=0``: the online grid is the batch recognition on all samples so far."""
    t, y = uneven_stream(np.random.default_rng(5))
    keep = np.arange(t.size) != 12  # batch recognition has no gate: leave the glitch out
    t, y = t[keep], y[keep]
    online = pf.OnlineFilter(correlated, "grid", onset_step=0.0)
    for j in (3, 10, t.size - 1):
        while online.belief.n_samples <= j:
            n = online.belief.n_samples
            online.update(t[n], y[n])
        batch = correlated.recognize(t[: j + 1], y[: j + 1])
        plain = correlated.recognize(t[: j + 1], y[: j + 1], temper_tasks=False)
        np.testing.assert_allclose(
            online.belief.log_probabilities, batch.log_probabilities, atol=1e-8
        )
        seen = ~np.isnan(y[: j + 1])
        power = evidence_power(t[: j + 1], seen, TAU)
        scores = plain.log_probabilities  # normalised: the constant cancels in the softmax
        prior = correlated.log_prior
        np.testing.assert_allclose(
            batch.log_probabilities, log_normalize(power * (scores - prior) + prior), atol=1e-9
        )


def test_the_option_is_validated(correlated):
    with pytest.raises(TypeError, match="temper_tasks"):
        pf.OnlineFilter(correlated, "mixture", temper_tasks="yes")
    with pytest.raises(TypeError, match="temper_tasks"):
        correlated.recognize(np.zeros(1), np.zeros((1, 3)), temper_tasks=None)
