"""Is a reported std a promise kept? Coverage of the true phase by an online filter.

Seeded synthetic trials (the toy assembly tasks) are streamed through an
:class:`phasefilter.OnlineFilter`; at 25, 50 and 75 % of the movement the belief's
``phase`` (and ``alpha``) of the true task is compared with the truth. An honest filter
has the truth inside ``mean +- 2 std`` about 95 % of the time, and normalised squared
errors (NEES) averaging 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import binomtest

from experiments.harness.sessions import STREAM_DELAY, STREAM_DROPOUT, STREAM_EVERY, STREAM_WARP
from phasefilter._core.validation import check_choice, check_int
from phasefilter.inference.online import OnlineFilter
from phasefilter.sim.human import constant_speed, random_time_warp
from phasefilter.sim.observe import MOCAP_NOISE, MocapModel
from phasefilter.sim.synthetic import delay_onset, toy_trial
from phasefilter.training.models import TaskLibrary

FloatArray = NDArray[np.float64]

CASES = ("constant", "warped", "onset", "streaming", "beyond")
CHECK_FRACTIONS = (0.25, 0.5, 0.75)
WARP_STRENGTH = 0.7
ONSET_DELAY = (0.3, 0.8)  # s
#: The "beyond" case: this many times slower than the slowest / faster than the fastest demo.
BEYOND = (1.25, 1.6)


@dataclass(frozen=True, slots=True)
class Coverage:
    """Phase and alpha errors of one method on one case, normalised by the reported std.

    Attributes
    ----------
    method, case : str
    phase_z, alpha_z : arrays, shape (n_checks,)
        ``(estimate - truth) / std`` at every check.
    phase_error : array, shape (n_checks,)
        ``|estimate - truth|`` of the phase.
    fraction : array, shape (n_checks,)
        The fraction of the movement each check was taken at (one of
        :data:`CHECK_FRACTIONS`).
    """

    method: str
    case: str
    phase_z: FloatArray
    alpha_z: FloatArray
    phase_error: FloatArray
    fraction: FloatArray

    def at(self, fraction: float) -> Coverage:
        """The checks taken at one fraction of the movement (e.g. 0.5)."""
        keep = np.isclose(self.fraction, fraction)
        return Coverage(
            self.method,
            self.case,
            self.phase_z[keep],
            self.alpha_z[keep],
            self.phase_error[keep],
            self.fraction[keep],
        )

    @property
    def phase_rmse(self) -> float:
        """Root mean squared phase error over the checks."""
        return float(np.sqrt(np.mean(self.phase_error**2)))

    @property
    def phase_coverage(self) -> float:
        """Fraction of checks with the true phase inside +-2 std."""
        return float(np.mean(np.abs(self.phase_z) <= 2.0))

    @property
    def phase_coverage_interval(self) -> tuple[float, float]:
        """95 % Wilson interval of the phase coverage (the checks as Bernoulli trials).

        The checks of one trial are correlated, so this is the narrowest the interval can
        honestly be: 90 checks at 0.90 give 0.82-0.95.
        """
        if not self.phase_z.size:
            return 0.0, 1.0
        inside = int(np.sum(np.abs(self.phase_z) <= 2.0))
        ci = binomtest(inside, self.phase_z.size).proportion_ci(0.95, method="wilson")
        return float(ci.low), float(ci.high)

    @property
    def alpha_coverage(self) -> float:
        """Fraction of checks with the true alpha inside +-2 std (constant-speed cases)."""
        return float(np.mean(np.abs(self.alpha_z) <= 2.0))

    @property
    def phase_nees(self) -> float:
        """Mean normalised squared phase error (1 for an honest Gaussian)."""
        return float(np.mean(self.phase_z**2))


def measure_coverage(
    library: TaskLibrary,
    method: str,
    case: str,
    n_trials: int = 30,
    seed: int = 0,
    **options: Any,
) -> Coverage:
    """Stream ``n_trials`` seeded trials (every 2nd sample, 5 mm noise) and check the belief.

    Parameters
    ----------
    library : TaskLibrary
        Fitted on the toy assembly tasks (:func:`phasefilter.sim.synthetic.make_toy_dataset`).
    method : str
        A registered estimator.
    case : {"constant", "warped", "onset", "streaming", "beyond"}
        Constant speed; a random time warp of strength 0.7 within each movement; the
        clock started 0.3-0.8 s before the onset (the hand rests meanwhile); or the
        streaming case of :mod:`experiments.harness.sessions` (warps up to 0.8, every 3rd
        sample, motion capture with 10 % dropped frames and occlusion bursts, every second
        trial's clock started 0.3-0.6 s early); or constant speed 1.25-1.6x slower than the
        slowest demonstration of the task (odd trials) or faster than the fastest (even).
    n_trials : int
    seed : int
    **options
        Estimator options (e.g. ``onset_std`` for the late-onset case).
    """
    case = check_choice(case, "case", CASES)
    n_trials = check_int(n_trials, "n_trials", minimum=1)
    rng = np.random.default_rng(seed)
    phase_z, alpha_z, phase_err, fractions = [], [], [], []
    streaming = case == "streaming"
    every = STREAM_EVERY if streaming else 2
    for i in range(n_trials):
        name = library.names[i % len(library)]
        strength = STREAM_WARP if streaming else WARP_STRENGTH
        warped = case in ("warped", "streaming")
        warp = random_time_warp(rng, strength) if warped else constant_speed
        if case == "beyond":
            durations = library[name].info["durations"]
            factor = rng.uniform(*BEYOND)
            duration = max(durations) * factor if i % 2 else min(durations) / factor
        else:
            duration = None  # toy_trial's default speed range
        trial = toy_trial(name, rng, duration=duration, warp=warp)
        if streaming:
            delay = rng.uniform(*STREAM_DELAY) if i % 2 else 0.0
        else:
            delay = rng.uniform(*ONSET_DELAY) if case == "onset" else 0.0
        seen = delay_onset(trial, delay) if delay else trial
        offset = seen.duration - trial.duration  # the true onset on the observation clock
        n_rest = seen.n_steps - trial.n_steps
        checks = {n_rest + int(round(f * trial.n_steps)): f for f in CHECK_FRACTIONS}
        true_alpha = library[name].duration / trial.duration
        online = OnlineFilter(library, method, **options)
        steps = np.arange(0, seen.n_steps, every)
        if streaming:
            ys = MocapModel(dropout=STREAM_DROPOUT).observe(seen.t[steps], seen.human[steps], rng)
        else:
            ys = seen.human[steps] + rng.normal(0.0, MOCAP_NOISE, (steps.size, seen.n_human))
        for j, y in zip(steps, ys, strict=True):
            belief = online.update(seen.t[j], y)
            due = [checks[k] for k in range(j, j + every) if k in checks]
            if due:
                u = np.clip((seen.t[j] - offset) / trial.duration, 0.0, 1.0)
                z_true = float(warp(np.array(u)))
                z = belief.phase(task=name)
                a = belief.alpha[name]
                phase_z.append((z.value - z_true) / max(z.std, 1e-12))
                phase_err.append(abs(z.value - z_true))
                alpha_z.append((a.value - true_alpha) / max(a.std, 1e-12))
                fractions.append(due[0])
    return Coverage(
        method,
        case,
        np.array(phase_z),
        np.array(alpha_z),
        np.array(phase_err),
        np.array(fractions),
    )
