"""The default observation noise: chosen from held-out demonstrations, never below a floor.

The fit residual alone is a poor observation noise: on clean demonstrations it is far
smaller than any sensor's noise, and on a skeleton it is correlated from frame to frame, so
``n`` samples carry much less than ``n`` samples' evidence. Either way the likelihood is
overconfident and one task takes p = 1.0 on the first few samples (SPEC section 9, "Noise").

``InteractionProMP.fit(..., obs_noise="auto")`` (the default) therefore adds a sensor noise
of standard deviation ``c * spread`` to each human DoF, where ``spread`` is the motion's
spread (:func:`human_spread`, the same for all DoFs; ``c`` has no units) and

    c = max(c_heldout, NOISE_FLOOR)

- ``c_heldout`` maximises the held-out evidence: each demonstration in turn is left out, the
  model refitted on the others, and the log-likelihood of ``n_eval`` samples of the
  left-out human DoFs at their own (known) phases is summed over the folds
  (:func:`heldout_noise_scale`). This is empirical Bayes on data the model has not seen; it
  absorbs the shape variation that the few demonstrations do not span and the residuals'
  correlation (measured on NuiSI v2: 1.3-4.9 cm on the wrist, by task);
- ``NOISE_FLOOR`` is a prior on sensors and on how far a new trial is from the
  demonstrations: no tracker is assumed better than 3 % of the motion's spread (5 mm on a
  reach of 17 cm spread). On clean synthetic demonstrations the held-out choice is the
  smallest value of the search, since nothing in them is noisy, and the floor decides. It
  was chosen among 2, 3 and 5 % on the synthetic toy data observed with 5 mm noise
  (experiments/calibration.py --defaults and experiments/loocv_toy.py): 2 % gave a phase
  coverage of 0.80 for both filters at constant speed, 3 % the same coverage (0.88 grid,
  0.93 Kalman) and recognition (0.98 at 25 % observed) as a library told the true 5 mm,
  5 % more coverage (0.91 / 0.99) but recognition 0.96. On real data the held-out choice
  lies far above the floor (8-32 % by task on NuiSI v2).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from phasefilter._core.linalg import cholesky
from phasefilter._core.types import FloatArray

#: Smallest sensor noise of ``obs_noise="auto"``, relative to each human DoF's spread.
NOISE_FLOOR = 0.03
#: Relative noise scales searched by the held-out evidence (log-spaced).
SCALE_GRID = np.geomspace(1e-3, 1.0, 31)
#: Human samples of each held-out demonstration that enter its evidence.
DEFAULT_N_EVAL = 30


@dataclass(frozen=True, slots=True)
class NoiseChoice:
    """What ``obs_noise="auto"`` chose and why.

    Attributes
    ----------
    sensor_std : array, shape (n_human,)
        The sensor noise standard deviation added to each human DoF (DoF units).
    scale : float
        ``c``: the chosen std relative to each DoF's spread.
    heldout_scale : float or None
        The held-out evidence's choice before the floor (None with < 3 demonstrations).
    spread : array, shape (n_human,)
        Standard deviation of each human DoF over all demonstration samples.
    """

    sensor_std: FloatArray
    scale: float
    heldout_scale: float | None
    spread: FloatArray

    def __repr__(self) -> str:
        heldout = "None" if self.heldout_scale is None else f"{self.heldout_scale:.4g}"
        return (
            f"NoiseChoice(sensor_std={self.sensor_std[0]:.4g}, scale={self.scale:.4g}, "
            f"heldout_scale={heldout})"
        )

    def to_info(self) -> dict[str, object]:
        """JSON-serialisable summary for a model's ``info``."""
        return {
            "obs_noise": "auto",
            "noise_scale": self.scale,
            "heldout_noise_scale": self.heldout_scale,
            "noise_floor": NOISE_FLOOR,
        }


def human_spread(humans: Sequence[FloatArray]) -> FloatArray:
    """The motion's spread, the same for every human DoF: array shape (n_human,), > 0.

    The root mean square over DoFs of each DoF's standard deviation over all samples. One
    value for all DoFs, because a sensor's noise does not depend on the direction of the
    motion (the human DoFs are taken to share one unit, e.g. a wrist's XYZ in metres; pass
    ``obs_noise`` per DoF when they do not).
    """
    allh = np.concatenate(list(humans), axis=0)
    rms = float(np.sqrt(np.mean(allh.var(axis=0))))
    scale = float(np.abs(allh).max()) if allh.size else 1.0
    return np.full(allh.shape[1], max(rms, 1e-9 * max(scale, 1.0)))


def heldout_noise_scale(
    humans: Sequence[FloatArray],
    phases: Sequence[FloatArray],
    fit_human: Callable[[list[int]], tuple[FloatArray, FloatArray, FloatArray]],
    basis: Callable[[FloatArray], FloatArray],
    spread: FloatArray,
    n_eval: int = DEFAULT_N_EVAL,
    scales: FloatArray = SCALE_GRID,
) -> tuple[float, FloatArray]:
    """The relative sensor noise that maximises the summed leave-one-out evidence.

    Parameters
    ----------
    humans : sequence of array, shape (n_steps_m, n_human)
        Human DoFs of each demonstration.
    phases : sequence of array, shape (n_steps_m,)
        The phase of each sample (the one the model is fitted with).
    fit_human : callable
        ``fit_human(indices) -> (mean_h, cov_h, residual_var_h)``: the human-block weight
        prior, shapes (n_human * n_basis,) and (n_human * n_basis,) * 2, and the fit
        residual variance (n_human,) of a model fitted on the demonstrations ``indices``.
    basis : callable
        ``basis(z) -> psi``, shape (n, n_basis).
    spread : array, shape (n_human,)
    n_eval : int
        Samples per held-out demonstration, evenly spaced over it.
    scales : array, shape (n_scales,)
        Candidate relative noise scales ``c``.

    Returns
    -------
    scale : float
        The best ``c``.
    evidence : array, shape (n_scales,)
        Summed held-out log evidence of each candidate.
    """
    n_demos = len(humans)
    evidence = np.zeros(scales.shape[0])
    for m in range(n_demos):
        mean_h, cov_h, resid = fit_human([i for i in range(n_demos) if i != m])
        y = humans[m]
        idx = np.unique(np.linspace(0, y.shape[0] - 1, n_eval).round().astype(int))
        psi = basis(phases[m][idx])  # (n, N)
        n_human, n_basis = y.shape[1], psi.shape[1]
        blocks = cov_h.reshape(n_human, n_basis, n_human, n_basis)
        # S[(j, d), (k, e)] = psi_j^T Sigma_de psi_k, observations ordered (sample, DoF)
        S = np.einsum("jn,dnem,km->jdke", psi, blocks, psi).reshape(idx.size * n_human, -1)
        pred = psi @ mean_h.reshape(n_human, n_basis).T
        r = (y[idx] - pred).reshape(-1)
        base = np.tile(resid, idx.size)
        unit = np.tile(spread**2, idx.size)
        for s, c in enumerate(scales):
            L = cholesky(S + np.diag(base + c**2 * unit), "held-out evidence covariance")
            white = np.linalg.solve(L, r)
            evidence[s] += -0.5 * white @ white - np.log(np.diag(L)).sum()
    return float(scales[int(np.argmax(evidence))]), evidence
