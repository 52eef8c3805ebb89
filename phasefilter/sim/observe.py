"""Motion-capture observation model: noise, dropouts and occlusion bursts (NaN = not seen)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_scalar

#: Noise std of a motion-capture marker (m): the package's one value for simulated streams.
MOCAP_NOISE = 0.005


@dataclass(frozen=True, slots=True)
class MocapModel:
    """How a 50 Hz marker system sees the wrist.

    Attributes
    ----------
    noise_std : float
        Gaussian noise per component (m); 5 mm by default.
    dropout : float
        Probability that a whole sample is lost.
    burst_rate : float
        Occlusion bursts per second (a Poisson process).
    burst_duration : (float, float)
        Range of a burst's length (s), uniform.
    partial : float
        Probability that a burst hides only some components (a random non-empty subset)
        instead of all of them.
    """

    noise_std: float = MOCAP_NOISE
    dropout: float = 0.05
    burst_rate: float = 0.3
    burst_duration: tuple[float, float] = (0.1, 0.4)
    partial: float = 0.5

    def __post_init__(self) -> None:
        check_scalar(self.noise_std, "noise_std", minimum=0.0)
        check_scalar(self.dropout, "dropout", minimum=0.0, maximum=1.0)
        check_scalar(self.burst_rate, "burst_rate", minimum=0.0)
        check_scalar(self.partial, "partial", minimum=0.0, maximum=1.0)
        lo, hi = self.burst_duration
        if not 0.0 <= lo <= hi:
            raise ValueError(
                f"Expected burst_duration (lo, hi) with 0 <= lo <= hi, got {self.burst_duration}"
            )

    def observe(self, t: FloatArray, truth: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Noisy, partly missing observations of ``truth``.

        Parameters
        ----------
        t : array, shape (n_steps,)
            Seconds.
        truth : array, shape (n_steps, n_dofs)
        rng : numpy.random.Generator

        Returns
        -------
        array, shape (n_steps, n_dofs), NaN where not seen
        """
        y = truth + rng.normal(0.0, self.noise_std, truth.shape)
        y[rng.random(t.shape[0]) < self.dropout] = np.nan
        span = float(t[-1] - t[0]) if t.size else 0.0
        for _ in range(rng.poisson(self.burst_rate * span)):
            start = rng.uniform(t[0], t[-1])
            stop = start + rng.uniform(*self.burst_duration)
            rows = (t >= start) & (t < stop)
            if rng.random() < self.partial:
                cols = rng.random(truth.shape[1]) < 0.5
                if not cols.any():
                    cols[rng.integers(truth.shape[1])] = True
            else:
                cols = np.ones(truth.shape[1], dtype=bool)
            y[np.ix_(rows, cols)] = np.nan
        return y
