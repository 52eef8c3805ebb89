"""Reported stds are promises: coverage of the true phase over seeded trials.

The +-2 std coverage should lie in [0.90, 0.99]. The library's correlation times are chosen
so that the demonstrations' own held-out timing is inside +-2 stds 95 % of the time
(:mod:`phasefilter.model.correlation`). With them the mixture is honest on every case:
constant speed, warped, late onset, streaming and people 1.25-1.6x slower or faster than
every demonstration (0.922-0.989 here, on 30 trials per case). The grid at constant speed
reaches 0.922 and on late onsets 0.978 (0.900 with 8 onset slots a task instead of 16);
its model has one speed per movement, so it is not honest on warped and streaming trials
(0.511 / 0.633), nor, just, on people beyond the demos (0.889): strict xfails. The Kalman
filter, which does not temper by default, is a strict xfail on late onsets (0.878),
streaming (0.844) and beyond the demos (0.789; 0.700 before its iterated update). The
xfails are strict so that a fix shows up here, and a separate floor catches regressions
(before the estimator seam: 0.42 and 0.71). The default estimator (the mixture, since it is
honest everywhere; the grid before) must be honest on every case.
"""

import numpy as np
import pytest

from experiments.harness.coverage import measure_coverage
from phasefilter.inference import DEFAULT_METHOD

HONEST = (0.90, 0.99)
CASES = [
    ("kalman", "constant"),
    ("kalman", "warped"),
    ("grid", "constant"),
    ("grid", "onset"),
    pytest.param("grid", "warped", marks=pytest.mark.xfail(strict=True, reason="0.511")),
    pytest.param("grid", "streaming", marks=pytest.mark.xfail(strict=True, reason="0.633")),
    pytest.param("kalman", "onset", marks=pytest.mark.xfail(strict=True, reason="0.878")),
    pytest.param("kalman", "streaming", marks=pytest.mark.xfail(strict=True, reason="0.844")),
    ("mixture", "constant"),
    ("mixture", "warped"),
    ("mixture", "onset"),
    ("mixture", "streaming"),
    # people 1.25-1.6x slower / faster than every demonstration
    ("mixture", "beyond"),
    pytest.param("grid", "beyond", marks=pytest.mark.xfail(strict=True, reason="0.889")),
    pytest.param("kalman", "beyond", marks=pytest.mark.xfail(strict=True, reason="0.789")),
]


@pytest.fixture(scope="module")
def coverage(library):
    cache = {}

    def get(method, case, **options):
        key = method, case, tuple(sorted(options.items()))
        if key not in cache:
            cache[key] = measure_coverage(library, method, case, n_trials=30, seed=1, **options)
        return cache[key]

    return get


@pytest.mark.parametrize(("method", "case"), CASES)
def test_phase_coverage_is_honest(coverage, method, case):
    result = coverage(method, case)
    print(f"{method} {case}: coverage {result.phase_coverage:.3f}, NEES {result.phase_nees:.2f}")
    assert HONEST[0] <= result.phase_coverage <= HONEST[1]


@pytest.mark.parametrize("case", ["constant", "warped", "onset", "streaming", "beyond"])
def test_the_default_estimator_is_honest_on_every_case(coverage, case):
    """A user who passes no method gets honest stds on every kind of stream."""
    result = coverage(DEFAULT_METHOD, case)
    assert HONEST[0] <= result.phase_coverage <= HONEST[1]
    assert np.isfinite(result.phase_nees) and result.phase_nees < 3.0


@pytest.mark.parametrize(
    ("method", "case"), [("grid", "constant"), ("kalman", "onset"), ("kalman", "warped")]
)
def test_coverage_floor(coverage, method, case):
    """No return to the collapsed stds of before (grid 0.42, Kalman warped 0.79 / 0.47)."""
    result = coverage(method, case)
    assert result.phase_coverage >= 0.85
    if case == "constant":
        assert result.alpha_coverage >= 0.85


@pytest.mark.parametrize("case", ["constant", "onset"])
def test_the_grid_latent_onset_is_honest_on_clocks_started_early(coverage, case):
    """The default latent onset against the paper's grid (``onset_step=0``): as honest at
    constant speed, and on late onsets, where the paper's grid covers 0.23, within a check
    or two of honest (0.889; the strict xfail above)."""
    result, paper = coverage("grid", case), coverage("grid", case, onset_step=0.0)
    assert (HONEST[0] if case == "constant" else 0.85) <= result.phase_coverage <= HONEST[1]
    assert result.phase_coverage > paper.phase_coverage - 0.02
    if case == "onset":
        assert paper.phase_coverage < 0.5


def test_kalman_nees_within_its_95_percent_band(coverage):
    """Mean of 90 squared normalised errors: chi2(90) / 90 lies in [0.73, 1.30] w.p. 0.95."""
    for case in ("constant", "warped"):
        nees = coverage("kalman", case).phase_nees
        assert 0.73 <= nees <= 1.30, (case, nees)


def test_grid_errors_stay_small(coverage):
    """Honest stds must not come from worse estimates: mean phase error at constant speed."""
    assert np.mean(coverage("grid", "constant").phase_error) < 0.01


def test_a_steady_model_with_some_rate_noise_makes_the_mixture_honest_on_warped_trials(library):
    """``steady=0.25`` (not the default: larger errors in every case, and 0.878 on people
    beyond the demos; see mixture.py)."""
    result = measure_coverage(library, "mixture", "warped", n_trials=30, seed=1, steady=0.25)
    assert HONEST[0] <= result.phase_coverage <= HONEST[1]
