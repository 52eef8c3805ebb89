"""The timing evidence's correlation time chosen by held-out forecast error, and honest stds.

Each task's ``noise_time`` (:mod:`phasefilter.model.correlation`) is first chosen on its own
demonstrations' held-out *timing*: the smallest correlation time whose held-out phases lie
within +-2 stds 95 % of the time. That rule buys honest stds by flattening the timing
evidence. What a user wants from the timing is the forecast of the rest of the movement, so
:func:`heldout_forecast_time` checks the choice against it: each demonstration in turn is held
out, its task refitted without it (the other tasks as fitted), and the default online
estimator is run on its first samples; the forecast of the not yet observed rest (the robot
DoFs, or the human ones without robot DoFs, each in units of its spread over the
demonstrations) is scored at 30 % and 60 % of the movement, for the tasks' own correlation
times and for one library-wide time of :data:`CANDIDATES`. A library-wide time replaces the
tasks' own only when its mean held-out squared error is lower by more than
:data:`TOLERANCE`.

The stds are then kept honest by widening, not by flattening: on the same held-out runs, at
the chosen correlation time, the factor by which the estimator's phase stds must grow for
95 % of the held-out phases to lie within +-2 of them (at least 1) is kept in every model's
``info["phase_std_scale"]`` (by estimator: the default's); its beliefs' phase and alpha stds
are multiplied by it (:class:`phasefilter.Belief`; the timing belief itself,
``phase_map``, and the forecast bands are the estimator's own).

Measured on NuiSI (``experiments.nuisi_timing``: the estimator's partner forecast at each
correlation time, on the training recordings left out in turn and on the test split): the
held-out error varies by 1-4 % over 0-1 s while the test split's varies by up to 2x
(sharp timing helps the test split's new people, who are faster or slower than every
training person); this check takes what the training recordings support and no more.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.library import TaskModels
from phasefilter.model.promp import InteractionModel
from phasefilter.training.task_time import refitted_folds, spaced

#: Library-wide correlation times (s) tried against the tasks' own.
CANDIDATES = (0.03, 0.1, 0.3, 1.0)
#: Fractions of each held-out demonstration after which its rest is forecast.
FRACTIONS = (0.3, 0.6)
#: Demonstrations of each task held out in turn (evenly spaced when there are more).
MAX_FOLDS = 8
#: Samples of a held-out demonstration streamed up to the last fraction (evenly spaced),
#: and samples of its rest scored.
MAX_STREAM = 40
MAX_REST = 40
#: Relative margin by which a library-wide time must beat the tasks' own.
TOLERANCE = 0.01
#: Share of held-out phases the widened +-2 std band must hold.
COVERAGE = 0.95


@dataclasses.dataclass(frozen=True)
class _Check:
    """One held-out forecast: its squared errors per candidate and its phase checks."""

    error: FloatArray  # (n_candidates,)
    ratio: FloatArray  # (n_candidates,): |phase error| / phase std


def heldout_forecast_time(
    by_task: Mapping[str, Sequence[Demonstration]],
    models: Mapping[str, InteractionModel],
    prior: Mapping[str, float] | None,
    fit_kwargs: Mapping[str, Any],
    fit: Callable[..., InteractionModel],
) -> tuple[dict[str, InteractionModel], dict[str, Any]]:
    """The models with the chosen correlation time and phase-std scale, and the report.

    Parameters
    ----------
    by_task : mapping of task name to demonstrations
        What the models were fitted on.
    models : mapping of task name to InteractionModel
        The fitted models (their own ``noise_time`` and the library's ``task_time``).
    prior : mapping of task name to float, optional
    fit_kwargs : mapping
        The fit's settings; a refit keeps them with the model's own sensor noise and
        correlation time.
    fit : callable
        ``InteractionProMP.fit``.

    Returns
    -------
    models : dict
        Every model with ``noise_time`` (when a library-wide time won) and the ``info`` keys
        ``forecast_time`` (the library-wide time, or None), ``phase_std_scale`` and
        ``heldout_forecast_error`` (mean held-out squared error per candidate, the tasks'
        own first).
    report : dict
        The same keys, and ``heldout_forecast_checks``.
    """
    from phasefilter.inference import DEFAULT_METHOD
    from phasefilter.inference.online import OnlineFilter

    names = list(models)
    scale = _spread(by_task)
    labels: list[float | None] = [None, *CANDIDATES]
    variants = [_with_time(models, tau) for tau in labels]
    checks: list[_Check] = []
    for name in names:
        demos, model = list(by_task[name]), models[name]
        for m, held in refitted_folds(demos, model, fit_kwargs, fit, MAX_FOLDS):
            held = dataclasses.replace(held, info={**model.info, **held.info})
            per_candidate = [
                _forecast_checks(
                    TaskModels(
                        {
                            **variant,
                            name: dataclasses.replace(held, noise_time=variant[name].noise_time),
                        },
                        prior,
                    ),
                    name,
                    demos[m],
                    scale,
                    lambda lib: OnlineFilter(lib, DEFAULT_METHOD),
                )
                for variant in variants
            ]
            for f in range(len(per_candidate[0])):
                checks.append(
                    _Check(
                        np.array([c[f][0] for c in per_candidate]),
                        np.array([c[f][1] for c in per_candidate]),
                    )
                )
    report: dict[str, Any] = {"heldout_forecast_checks": len(checks)}
    if not checks:
        return dict(models), {**report, "forecast_time": None, "phase_std_scale": {}}
    error = np.mean([c.error for c in checks], axis=0)
    chosen = choose(error)
    ratios = np.array([c.ratio[chosen] for c in checks])
    ratios = ratios[np.isfinite(ratios)]
    std_scale = 1.0
    if ratios.size and _linear(models):
        std_scale = max(1.0, float(np.quantile(ratios, COVERAGE)) / 2.0)
    report.update(
        forecast_time=labels[chosen],
        phase_std_scale={DEFAULT_METHOD: std_scale},
        heldout_forecast_error={
            ("own" if tau is None else f"{tau:g}"): float(e)
            for tau, e in zip(labels, error, strict=True)
        },
    )
    info = {k: report[k] for k in ("forecast_time", "phase_std_scale", "heldout_forecast_error")}
    out = {n: dataclasses.replace(m, info={**m.info, **info}) for n, m in variants[chosen].items()}
    return out, report


def choose(error: FloatArray, tolerance: float = TOLERANCE) -> int:
    """Index of the candidate kept: the lowest error, if clearly below the tasks' own.

    ``error[0]`` is the tasks' own times'; another wins only if lower by more than
    ``tolerance`` (relative), else 0.
    """
    best = int(np.argmin(error))
    return best if error[best] < (1.0 - tolerance) * error[0] else 0


def _with_time(
    models: Mapping[str, InteractionModel], tau: float | None
) -> dict[str, InteractionModel]:
    """The models with one library-wide ``noise_time`` (None: their own)."""
    if tau is None:
        return dict(models)
    return {n: dataclasses.replace(m, noise_time=tau) for n, m in models.items()}


def _linear(models: Mapping[str, InteractionModel]) -> bool:
    """Whether every model's phase is the demonstrations' linear time (the checks' truth)."""
    return all(m.info.get("phase", "linear") == "linear" for m in models.values())


def _spread(by_task: Mapping[str, Sequence[Demonstration]]) -> FloatArray:
    """Each forecast DoF's spread over all demonstrations (robot, or human without any)."""
    values = np.concatenate([_targets(d) for ds in by_task.values() for d in ds])
    return np.maximum(np.nanstd(values, axis=0), 1e-9)


def _targets(demo: Demonstration) -> FloatArray:
    return demo.robot if demo.n_robot else demo.human


def _forecast_checks(
    library: TaskModels,
    task: str,
    demo: Demonstration,
    scale: FloatArray,
    make_filter: Callable[[TaskModels], Any],
) -> list[tuple[float, float]]:
    """Per fraction: mean squared scaled error of the rest's forecast, and the phase ratio."""
    last = max(FRACTIONS)
    end = max(int(round(last * demo.n_steps)), 2)
    stream = spaced(np.arange(end), MAX_STREAM)
    cuts = [max(int(round(f * demo.n_steps)) - 1, 1) for f in FRACTIONS]
    online = make_filter(library)
    out: list[tuple[float, float]] = []
    fed = 0
    for cut in cuts:
        upto = stream[stream <= cut]
        for j in upto[fed:]:
            belief = online.update(demo.t[j], demo.human[j])
        fed = upto.size
        t_now = demo.t[upto[-1]]
        rest = spaced(np.flatnonzero(demo.t > t_now), MAX_REST)
        if rest.size == 0:
            continue
        if demo.n_robot:
            forecast = online.predict_robot_mean(demo.t[rest], task)
        else:
            forecast = belief.predict(demo.t[rest], task).human.mean
        err = float(np.mean(((forecast - _targets(demo)[rest]) / scale) ** 2))
        phase = belief.phase(t_now, task)
        ratio = abs(phase.value - float(demo.phase[upto[-1]])) / max(phase.std, 1e-9)
        out.append((err, ratio))
    return out
