"""The onset of a movement in a raw stream that starts at rest.

Every model measures time from the onset of the human movement (``t = 0``); recordings and
live streams usually start earlier, with the person at rest. :func:`detect_onset` finds the
first sample at which the human DoFs have moved more than ``threshold`` from where they
rested (a displacement test, robust to a sensor's jitter where a speed test is not). It is
causal: the decision at a sample uses only the samples up to it, so the same rule can run
online on a live stream (:class:`OnsetDetector`) and offline on demonstrations
(:func:`trim_to_onset`). Training and run time must use the same rule: phase 0 is then
"moved ``threshold`` from rest", the same for both.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.validation import check_float_array, check_int, check_scalar
from phasefilter.model.demonstration import Demonstration

#: Default displacement threshold, relative to the motion's spread (noise.human_spread).
DEFAULT_THRESHOLD_FRACTION = 0.1
#: A threshold for noisy streams is at least this many times the norm of the sensor noise std
#: (jitter at rest then starts a trial with odds of a 7-sigma event for three DoFs).
ONSET_NOISE_FACTOR = 4.0
#: The rest window may spread this fraction of the threshold before the detector warns that
#: the stream did not start at rest (3/4: noise at a noise-robust threshold stays below it).
REST_SPREAD_FRACTION = 0.75
#: Seconds of samples averaged into the rest pose.
DEFAULT_REST_WINDOW = 0.2
#: Displaced samples that must follow the first one before it counts as the onset: a
#: movement is continuous, a glitch (one sample 100x the range, a marker swap) is not. The
#: onset time is the first displaced sample's either way; the decision comes this many
#: samples later (at 100 Hz, 20 ms).
DEFAULT_CONFIRM = 2


def default_threshold(demos: list[Demonstration]) -> float:
    """``DEFAULT_THRESHOLD_FRACTION`` times the demonstrations' human spread (DoF units)."""
    from phasefilter.model.noise import human_spread

    return float(DEFAULT_THRESHOLD_FRACTION * human_spread([d.human for d in demos])[0])


def noise_robust_threshold(threshold: float, sensor_std: ArrayLike) -> float:
    """``threshold``, raised to ``ONSET_NOISE_FACTOR`` times the norm of ``sensor_std``.

    Parameters
    ----------
    threshold : float
        DoF units, e.g. :func:`default_threshold`.
    sensor_std : array_like, shape (n_human,)
        The sensor noise std per human DoF.
    """
    noise = float(np.linalg.norm(np.asarray(sensor_std, dtype=np.float64)))
    return float(max(threshold, ONSET_NOISE_FACTOR * noise))


#: The most samples the rest pose is averaged over (a clock that does not advance never
#: leaves the rest window; the detector's memory stays bounded all the same).
MAX_REST_SAMPLES = 5000


@dataclass
class OnsetDetector:
    """Online onset detection on a stream of human samples.

    Parameters
    ----------
    threshold : float
        Distance from the rest pose (Euclidean over the human DoFs, DoF units) that marks the
        onset, > 0.
    rest_window : float
        Seconds of the first samples whose (NaN-ignoring) mean is the rest pose.
    confirm : int
        Displaced samples that must follow the first displaced one, with no sample back
        within the threshold between them (fully occluded samples do not count), before it
        is the onset (:data:`DEFAULT_CONFIRM`; 0: the first displaced sample at once).

    Attributes
    ----------
    onset : float or None
        Time of the onset once detected (the stream's clock): the first sample of the
        confirmed run.
    pending : list of (float, array)
        The samples of the run since that first one, including the latest: what a caller
        that starts filtering at the onset has not fed yet.

    Warns
    -----
    UserWarning
        When the samples of the rest window already spread more than ``REST_SPREAD_FRACTION``
        of the threshold:
        the stream did not start at rest, and the onset may lie before its first sample.
    """

    threshold: float
    rest_window: float = DEFAULT_REST_WINDOW
    confirm: int = DEFAULT_CONFIRM
    onset: float | None = None
    pending: list = field(default_factory=list)
    _t0: float | None = None
    _rest: list | None = None
    _checked: bool = False
    _last_t: float | None = None
    _n_dofs: int | None = None

    def __post_init__(self) -> None:
        self.threshold = check_scalar(self.threshold, "threshold", 0.0, strict_min=True)
        self.rest_window = check_scalar(self.rest_window, "rest_window", minimum=0.0)
        self.confirm = check_int(self.confirm, "confirm", minimum=0)
        self._rest = []

    def update(self, t: float, y: ArrayLike) -> float | None:
        """Take one sample (NaN = occluded); return the onset time once it is detected.

        Raises
        ------
        ValueError, TypeError
            A time that is not finite or goes backwards, a sample that is not 1-D, holds
            an infinity, or has another number of DoFs than the first; the detector is then
            unchanged.
        """
        t = check_scalar(t, "t")
        if self._last_t is not None and t < self._last_t:
            raise ValueError(
                f"Expected t >= {self._last_t:.6g} (the previous sample's; time must not go "
                f"backwards), got {t:.6g}"
            )
        y = check_float_array(y, "y", ndim=1, allow_nan=True)
        if self._n_dofs is not None and y.shape != (self._n_dofs,):
            raise ValueError(f"Expected y with shape ({self._n_dofs},), got {y.shape}")
        self._n_dofs, self._last_t = y.shape[0], t
        if self.onset is not None:
            return self.onset
        if self._t0 is None:
            self._t0 = float(t)
        if float(t) - self._t0 <= self.rest_window or not self._rest:
            if not np.isnan(y).all() and len(self._rest) < MAX_REST_SAMPLES:
                self._rest.append(y)  # bounded: a frozen clock never ends the window
            return None
        rest = np.nanmean(np.array(self._rest), axis=0)
        if not self._checked:
            self._checked = True
            spread = np.nanmax(np.linalg.norm(np.nan_to_num(np.array(self._rest) - rest), axis=1))
            if spread > REST_SPREAD_FRACTION * self.threshold:
                warnings.warn(
                    f"The stream does not start at rest: it moved {spread:.4g} (threshold "
                    f"{self.threshold:.4g}) within its first {self.rest_window:.4g} s, so the "
                    "onset may lie before its first sample",
                    UserWarning,
                    stacklevel=3,
                )
        seen = ~np.isnan(y) & ~np.isnan(rest)
        if not seen.any():
            return None  # occluded: neither counts nor breaks a run
        if np.linalg.norm(y[seen] - rest[seen]) > self.threshold:
            self.pending.append((float(t), y))
            if len(self.pending) > self.confirm:
                self.onset = self.pending[0][0]
        else:
            self.pending.clear()  # back at rest: what moved was a glitch
        return self.onset


def detect_onset(
    t: ArrayLike,
    y: ArrayLike,
    threshold: float,
    rest_window: float = DEFAULT_REST_WINDOW,
    confirm: int = DEFAULT_CONFIRM,
) -> float | None:
    """Time of the first sample that moved more than ``threshold`` from rest, or None.

    The first of ``confirm + 1`` such samples in a row (:class:`OnsetDetector`).

    Parameters
    ----------
    t : array_like, shape (n_steps,)
        Seconds, increasing.
    y : array_like, shape (n_steps, n_human)
        Human DoFs (NaN = occluded).
    threshold, rest_window, confirm :
        As in :class:`OnsetDetector`.
    """
    t = check_float_array(t, "t", ndim=1)
    y = check_float_array(y, "y", ndim=2, allow_nan=True)
    if y.shape[0] != t.shape[0]:
        raise ValueError(f"Expected y with {t.shape[0]} rows to match t, got {y.shape}")
    detector = OnsetDetector(threshold, rest_window, confirm)
    for tj, yj in zip(t, y, strict=True):
        if detector.update(tj, yj) is not None:
            return detector.onset
    return None


def trim_to_onset(
    demo: Demonstration, threshold: float, rest_window: float = DEFAULT_REST_WINDOW
) -> Demonstration:
    """The demonstration from its detected onset on (``t = 0`` there); unchanged if none."""
    onset = detect_onset(demo.t, demo.human, threshold, rest_window)
    if onset is None:
        return demo
    keep = demo.t >= onset
    if keep.sum() < 2:
        return demo
    return Demonstration(demo.t[keep], demo.human[keep], demo.robot[keep])
