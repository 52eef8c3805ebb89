"""The task evidence's correlation time, chosen on the demonstrations' own recognition (SPEC 9).

A task's timing correlation time (``noise_time``, :mod:`phasefilter.model.correlation`) is
chosen on its own demonstrations' held-out timing. How far the *task* evidence is to be
tempered (:class:`~phasefilter.model.correlation.EvidenceCount`) can only be seen against
the other tasks: each demonstration in turn is held out, its task refitted without it, and
its first 10 / 25 / 50 / 75 % recognised among all tasks; the correlation time whose tempered
probabilities give the true task the best summed log score (a proper rule: it rewards
being right and sure, and punishes being wrong and sure) is the library's ``task_time``.

Measured with the held-out recognition (summed log score of the true task over the checks,
untempered -> at the chosen time):

- NuiSI, the dataset authors' training split (4 actions, 80 checks per observed agent):
  -584.5 -> -34.8 at 1.0 s (agent 1 observed), -448.2 -> -37.5 at 0.75 s (agent 2);
- the toy tasks (3 tasks, 60 checks): -19.1 -> -16.7 at 0.032 s;
- two synthetic tasks apart only in their level by 3.3 prior stds (six demonstrations
  each): -67.1 -> -19.6 at 0.1 s; 16 prior stds apart: right and sure untempered, so 0.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray
from phasefilter.model.correlation import (
    SCORE_FRACTIONS,
    TIME_GRID,
    evidence_power,
)
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.phase_map import log_normalize
from phasefilter.model.promp import InteractionModel

#: Demonstrations of each task held out in turn (evenly spaced when there are more).
MAX_FOLDS = 5
#: Samples of each held-out prefix recognised (evenly spaced when it has more), and alpha
#: nodes per task: the check is a task's marginal evidence, which a coarse grid and a
#: thinned stream give nearly as well, at a fraction of a library fit's cost.
MAX_STREAM = 48
N_ALPHA = 12
#: Fractions of each held-out demonstration recognised: the start too, where a wrong task
#: is most often sure of itself (the toy tasks: 0 untempered without the 10 %).
FRACTIONS = (0.1, *SCORE_FRACTIONS)


def _marginal_scores(
    models: Sequence[InteractionModel], grids: Sequence[Any], t: FloatArray, y: FloatArray
) -> FloatArray:
    """Each model's ``log sum_alpha p(y | alpha) p(alpha)`` on its grid, shape (n_tasks,)."""
    from phasefilter.inference.grid.posterior import grid_log_likelihood

    out = np.empty(len(models))
    for k, (model, grid) in enumerate(zip(models, grids, strict=True)):
        joint = grid_log_likelihood(model, t, y, grid.alphas)[0] + grid.log_prior
        top = joint.max()
        out[k] = top + np.log(np.exp(joint - top).sum())
    return out


def spaced(idx: NDArray[np.intp], n: int) -> NDArray[np.intp]:
    """At most ``n`` of the indices ``idx``, evenly spaced, the first and last kept."""
    if idx.size <= n:
        return idx
    return idx[np.unique(np.linspace(0, idx.size - 1, n).round().astype(int))]


def refitted_folds(
    demos: Sequence[Demonstration],
    model: InteractionModel,
    fit_kwargs: Mapping[str, Any],
    fit: Callable[..., InteractionModel],
    max_folds: int,
) -> Iterator[tuple[int, InteractionModel]]:
    """Each held-out demonstration's index and the model refitted without it.

    At most ``max_folds`` demonstrations, evenly spaced, are held out in turn (none with
    fewer than 3); a refit keeps the fit's settings with ``model``'s own sensor noise,
    correlation time and coupling, so nothing is chosen again.
    """
    if len(demos) < 3:
        return
    refit = {
        **fit_kwargs,
        "noise_time": model.noise_time,
        "coupling": model.info.get("coupling", 1.0),
    }
    if "sensor_std" in model.info:
        refit["obs_noise"] = model.info["sensor_std"]
    folds = np.unique(np.linspace(0, len(demos) - 1, min(max_folds, len(demos))).round())
    for m in folds.astype(int):
        yield int(m), fit([*demos[:m], *demos[m + 1 :]], **refit)


def heldout_task_time(
    by_task: Mapping[str, Sequence[Demonstration]],
    models: Mapping[str, InteractionModel],
    log_prior: FloatArray,
    fit_kwargs: Mapping[str, Any],
    fit: Callable[..., InteractionModel],
    times: FloatArray = TIME_GRID,
) -> tuple[float, FloatArray, int]:
    """The correlation time whose tempered task probabilities score held-out demos best.

    Parameters
    ----------
    by_task : mapping of task name to demonstrations
        What the models were fitted on (trimmed to the onset where the library was).
    models : mapping of task name to InteractionModel
        The fitted models, in the library's order.
    log_prior : array, shape (n_tasks,)
    fit_kwargs : mapping
        The fit's settings; a refit keeps them, with the model's own sensor noise and
        correlation time (nothing is chosen again).
    times : array, shape (n_times,)
        Candidate correlation times (s), ascending; the first of the best scores wins.

    Returns
    -------
    tau : float
        0 when no task has 3 demonstrations (nothing to hold out).
    score : array, shape (n_times,)
        Summed log probability of the true task over the checks.
    n_checks : int
    """
    from phasefilter.inference.grid.nodes import alpha_grids
    from phasefilter.inference.grid.posterior import DEFAULT_REACH, DEFAULT_SPACING, DEFAULT_WIDEN

    def grids_of(ms: Sequence[InteractionModel]) -> list[Any]:
        return list(alpha_grids(tuple(ms), N_ALPHA, DEFAULT_WIDEN, DEFAULT_REACH, DEFAULT_SPACING))

    names = list(models)
    full = [models[n] for n in names]
    full_grids = grids_of(full)
    score = np.zeros(times.shape[0])
    n_checks = 0
    for k, name in enumerate(names):
        demos = list(by_task[name])
        for m, held in refitted_folds(demos, full[k], fit_kwargs, fit, MAX_FOLDS):
            fold = full[:k] + [held] + full[k + 1 :]
            grids = full_grids[:k] + grids_of([held]) + full_grids[k + 1 :]
            demo = demos[m]
            for fraction in FRACTIONS:
                end = max(int(round(fraction * demo.n_steps)), 2)
                idx = spaced(np.arange(end), MAX_STREAM)
                t, y = demo.t[idx], demo.human[idx]
                raw = _marginal_scores(fold, grids, t, y)
                seen = ~np.isnan(y)
                for i, tau in enumerate(times):
                    power = evidence_power(t, seen, float(tau))
                    score[i] += log_normalize(power * raw + log_prior)[k]
                n_checks += 1
    if n_checks == 0:
        return 0.0, score, 0
    return float(times[int(np.argmax(score))]), score, n_checks
