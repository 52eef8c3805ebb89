"""Learning an Interaction ProMP from demonstrations (SPEC section 3).

Ridge regression per demonstration, the regularised weight Gaussian, the noise choice and
the alpha prior.

:meth:`phasefilter.InteractionProMP.fit` documents the options; :func:`fit_arguments` does
the work and returns the model's constructor arguments.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import (
    check_choice,
    check_float_array,
    check_int,
    check_noise_std,
    check_scalar,
)
from phasefilter.model import correlation, noise
from phasefilter.model.basis import GaussianBasis
from phasefilter.model.demonstration import Demonstration, check_demonstrations
from phasefilter.training.coupling import coupled_cov, heldout_coupling


def fit_arguments(
    demos: Sequence[Demonstration], n_basis: int, options: Mapping[str, Any]
) -> dict[str, Any]:
    """The :class:`phasefilter.InteractionProMP` constructor arguments learnt from ``demos``.

    ``options`` holds the keyword arguments of :meth:`phasefilter.InteractionProMP.fit`
    (every one, with its default), which documents them.
    """
    basis_width, ridge = options["basis_width"], options["ridge"]
    shrinkage, jitter, obs_noise = options["shrinkage"], options["jitter"], options["obs_noise"]
    min_alpha_std, outside, phase = options["min_alpha_std"], options["outside"], options["phase"]
    align, phases = options["align"], options["phases"]
    noise_time, coupling = options["noise_time"], options["coupling"]
    if isinstance(coupling, str) and coupling != "auto":
        raise ValueError(f"Expected coupling 'auto' or a float in [0, 1], got {coupling!r}")
    if not isinstance(coupling, str):
        coupling = check_scalar(coupling, "coupling", minimum=0.0, maximum=1.0)
    if noise_time == "forecast":
        raise ValueError(
            "Expected noise_time 'auto' or a float >= 0 for one model; 'forecast' checks the "
            "choice with every task's held-out forecast: use TaskLibrary.fit"
        )
    if isinstance(noise_time, str):
        check_choice(noise_time, "noise_time", ("auto",))
    else:
        noise_time = check_scalar(noise_time, "noise_time", minimum=0.0)
    demos = check_demonstrations(demos)
    basis = GaussianBasis(check_int(n_basis, "n_basis", minimum=2), basis_width, outside)
    settings = {
        "ridge": check_scalar(ridge, "ridge", minimum=0.0),
        "shrinkage": check_scalar(shrinkage, "shrinkage", minimum=0.0, maximum=1.0),
        "jitter": check_scalar(jitter, "jitter", minimum=0.0),
    }
    min_alpha_std = check_scalar(min_alpha_std, "min_alpha_std", minimum=0.0)
    phase = check_choice(phase, "phase", PHASE_MODES)
    n_human = demos[0].n_human
    auto = isinstance(obs_noise, str)
    if auto and obs_noise != "auto":
        raise ValueError(f"Expected obs_noise 'auto' or a float >= 0, got {obs_noise!r}")
    if not auto:
        sensor = check_noise_std(obs_noise, "obs_noise", n_human)
    _check_human_moves(demos)
    given = phases is not None
    if given:
        phases = check_demo_phases(phases, demos)
    elif phase == "aligned":
        from phasefilter.model.alignment import align_demonstrations

        alignment = align_demonstrations(
            demos,
            lambda ph: _regression(demos, ph, basis, settings),
            basis=basis,
            **(align or {}),
        )
        phases = list(alignment.phases)
    else:
        phases = [demo.phase for demo in demos]
    fit = _regression(demos, phases, basis, settings)
    extra: dict[str, Any] = {"phase": "given" if given else phase}
    if phase == "aligned" and not given:
        from phasefilter.model.alignment import TimingProfile

        timing = TimingProfile.from_warps(alignment.knots, np.array([d.duration for d in demos]))
        extra.update(phase="aligned", alignment=alignment.to_info(), timing=timing.to_info())
    if auto:
        choice = _auto_noise(demos, phases, fit, basis, settings)
        sensor = choice.sensor_std
        extra.update(choice.to_info())
    noise_var = fit.residual_var.copy()
    noise_var[:n_human] += sensor**2
    noise_var = np.maximum(noise_var, 1e-12)

    durations = np.array([demo.duration for demo in demos])
    duration, alpha_mean, alpha_std = alpha_prior(durations, min_alpha_std)
    info = {
        "n_demos": len(demos),
        **settings,
        "obs_noise": sensor.tolist(),
        "min_alpha_std": min_alpha_std,
        "durations": durations.tolist(),
        **extra,
    }
    info["sensor_std"] = sensor.tolist()
    if auto:
        info["obs_noise"] = "auto"
    args = {
        "basis": basis,
        "mean": fit.mean,
        "cov": fit.cov,
        "noise_var": noise_var,
        "n_human": n_human,
        "n_robot": demos[0].n_robot,
        "duration": duration,
        "alpha_mean": alpha_mean,
        "alpha_std": alpha_std,
        "info": info,
    }
    if noise_time == "auto":
        noise_time, report = _auto_noise_time(demos, phases, fit, args, settings)
        info.update(report)
    args["noise_time"] = noise_time
    if coupling == "auto":
        coupling, report = heldout_coupling(
            demos, lambda m: _fold_model(demos, m, fit, args, settings)
        )
        info.update(report)
    info["coupling"] = coupling
    args["cov"] = coupled_cov(fit.cov, n_human * basis.n_basis, coupling)
    return args


PHASE_MODES = ("linear", "aligned")


def alpha_prior(durations: FloatArray, min_alpha_std: float) -> tuple[float, float, float]:
    """``D_nom`` (the mean duration, s) and the alpha prior's mean and std of demo durations.

    Each demonstration's alpha is ``D_nom / D_m``; the std is at least ``min_alpha_std``
    times the mean (and 1e-9).
    """
    duration = float(durations.mean())
    alphas = duration / durations
    alpha_mean = float(alphas.mean())
    return duration, alpha_mean, max(float(alphas.std(ddof=1)), min_alpha_std * alpha_mean, 1e-9)


@dataclass(frozen=True, slots=True)
class Regression:
    """Per-demonstration weights at given phases and the Gaussian fitted to them.

    Attributes
    ----------
    weights : array, shape (n_demos, n_dofs * n_basis)
    mean : array, shape (n_dofs * n_basis,)
    cov : array, shape (n_dofs * n_basis, n_dofs * n_basis)
        Regularised as :meth:`InteractionProMP.fit` says.
    residual_var : array, shape (n_dofs,)
        Mean squared regression residual of each DoF.
    """

    weights: FloatArray
    mean: FloatArray
    cov: FloatArray
    residual_var: FloatArray


def regularised_cov(
    weights: FloatArray, shrinkage: float, jitter: float, n_basis: int
) -> FloatArray:
    """``(1 - s) S + s diag(S) + eps_d I`` of weight vectors, shape (n_weights, n_weights).

    ``eps_d`` is ``jitter`` times the mean diagonal of DoF ``d``'s own block (plus 1e-12),
    so the units of one DoF (the robot's joints in radians or millidegrees) never change
    the regularisation, and so the recognition, of another (the human's).
    """
    sample_cov = np.cov(weights, rowvar=False, ddof=1)
    diag = np.diag(sample_cov)
    block_scale = diag.reshape(-1, n_basis).mean(axis=1)
    eps = np.repeat(jitter * block_scale + 1e-12, n_basis)
    return (1.0 - shrinkage) * sample_cov + shrinkage * np.diag(diag) + np.diag(eps)


def _regression(
    demos: Sequence[Demonstration],
    phases: Sequence[FloatArray],
    basis: GaussianBasis,
    settings: dict[str, float],
) -> Regression:
    """Ridge weights of every demonstration at its phases, and their mean and covariance."""
    weights, sq_residual, n_samples = [], np.zeros(demos[0].dofs.shape[1]), 0
    ridge = settings["ridge"] * np.eye(basis.n_basis)
    for demo, z in zip(demos, phases, strict=True):
        psi = basis(z)
        dofs = demo.dofs
        W = np.linalg.solve(psi.T @ psi + ridge, psi.T @ dofs)  # (n_basis, n_dofs)
        sq_residual += ((dofs - psi @ W) ** 2).sum(axis=0)
        n_samples += demo.n_steps
        weights.append(W.T.reshape(-1))
    weights = np.array(weights)
    cov = regularised_cov(weights, settings["shrinkage"], settings["jitter"], basis.n_basis)
    return Regression(weights, weights.mean(axis=0), cov, sq_residual / n_samples)


def _auto_noise(
    demos: Sequence[Demonstration],
    phases: Sequence[FloatArray],
    fit: Regression,
    basis: GaussianBasis,
    settings: dict[str, float],
) -> noise.NoiseChoice:
    """``obs_noise="auto"``: the held-out evidence's sensor noise, floored (module noise)."""
    n_human = demos[0].n_human
    n_h = n_human * basis.n_basis
    spread = noise.human_spread([d.human for d in demos])
    heldout = None
    if len(demos) >= 3:

        def fit_human(keep: list[int]) -> tuple[FloatArray, FloatArray, FloatArray]:
            w = fit.weights[keep, :n_h]
            cov = regularised_cov(w, settings["shrinkage"], settings["jitter"], basis.n_basis)
            return w.mean(axis=0), cov, fit.residual_var[:n_human]

        heldout, _ = noise.heldout_noise_scale(
            [d.human for d in demos], phases, fit_human, basis, spread
        )
    scale = max(heldout or 0.0, noise.NOISE_FLOOR)
    return noise.NoiseChoice(scale * spread, scale, heldout, spread)


def _auto_noise_time(
    demos: Sequence[Demonstration],
    phases: Sequence[FloatArray],
    fit: Regression,
    args: dict[str, Any],
    settings: dict[str, float],
) -> tuple[float, dict[str, Any]]:
    """``noise_time="auto"``: the held-out timing's correlation time (module correlation).

    Fold m refits the weight Gaussian, the nominal duration and the alpha prior without
    demonstration m (the noise is the full fit's) and streams m's human samples, at their
    recorded times, into the alpha grid; the timing weights of every candidate ``tau``
    then reweight the same per-sample evidence.
    """
    from phasefilter.model.phase_map import PhaseMap

    n_demos = len(demos)
    if n_demos < 3:
        return 0.0, {"noise_time": 0.0, "heldout_noise_time": None}
    held = np.unique(np.linspace(0, n_demos - 1, min(n_demos, correlation.MAX_FOLDS)).round())
    held = held.astype(int)
    last = max(correlation.SCORE_FRACTIONS)
    # the samples streamed from each held-out demonstration, thinned to at most MAX_STREAM
    streams = [
        np.unique(
            np.linspace(0, round(last * d.n_steps) - 1, correlation.MAX_STREAM).round()
        ).astype(int)
        for d in (demos[m] for m in held)
    ]
    from phasefilter.inference.grid.posterior import alpha_grid

    folds = [
        (model, alpha_grid(model))
        for model in (_fold_model(demos, m, fit, args, settings) for m in held)
    ]
    increments = _heldout_increments([demos[m] for m in held], folds, streams)

    def timing_of(f: int, fraction: float, times: FloatArray) -> tuple[Any, Any, float]:
        demo, (model, grid), idx = demos[held[f]], folds[f], streams[f]
        n = max(2, int(np.searchsorted(idx, fraction * demo.n_steps)))
        t = demo.t[idx[:n]]
        observed = ~np.isnan(demo.human[idx[:n]])
        mean, std = np.empty(times.size), np.empty(times.size)
        for i, tau in enumerate(times):
            w = correlation.timing_weights(t, observed, float(tau))
            log_density = increments[f][:, :n] @ w + grid.log_prior_density
            pm, _ = PhaseMap.from_grid(grid.alphas, log_density, model.duration)
            mean[i], std[i] = (v * float(t[-1]) / model.duration for v in pm.alpha())
        return mean, std, float(phases[held[f]][idx[n - 1]])

    times = correlation.TIME_GRID
    tau, score, coverage = correlation.heldout_noise_time(held.size, timing_of, times)
    report = {
        "noise_time": tau,
        "heldout_noise_time": tau,
        "heldout_timing_coverage": float(coverage[np.argmin(np.abs(times - tau))]),
        "heldout_timing_coverage_independent": float(coverage[0]),
        "heldout_timing_times": times.tolist(),
        "heldout_timing_score": score.tolist(),
        "heldout_timing_coverages": coverage.tolist(),
        # which rule chose tau: the held-out coverage target, or the log score where no
        # candidate reached it (correlation.heldout_noise_time)
        "heldout_timing_rule": "coverage" if correlation.keeps_promise(coverage).any() else "score",
    }
    return tau, report


def _fold_model(
    demos: Sequence[Demonstration],
    m: int,
    fit: Regression,
    args: dict[str, Any],
    settings: dict[str, float],
) -> Any:
    """The model fitted without demonstration ``m``, with the full fit's noise and settings."""
    from phasefilter.model.promp import InteractionModel

    keep = [i for i in range(len(demos)) if i != m]
    w = fit.weights[keep]
    durations = np.array([demos[i].duration for i in keep])
    duration, alpha_mean, alpha_std = alpha_prior(durations, args["info"]["min_alpha_std"])
    cov = regularised_cov(w, settings["shrinkage"], settings["jitter"], args["basis"].n_basis)
    model = InteractionModel(
        **{
            **args,
            "mean": w.mean(axis=0),
            "cov": cov,
            "duration": duration,
            "alpha_mean": alpha_mean,
            "alpha_std": alpha_std,
            "info": {},
        }
    )
    return model


def _heldout_increments(
    demos: Sequence[Demonstration],
    folds: Sequence[tuple[Any, Any]],
    streams: Sequence[NDArray[np.intp]],
) -> list[FloatArray]:
    """Per fold the held-out samples' predictive log-likelihoods, arrays (n_alpha, n_f).

    Fold f streams the samples ``streams[f]`` of its demonstration ``demos[f]`` through its
    grid; all folds run in one pass, and a shorter stream repeats its last sample, whose
    increments are cut.
    """
    from phasefilter.inference.grid.increments import stream_increments

    ends = [idx.size for idx in streams]
    pick = [
        idx[np.minimum(np.arange(max(ends)), n - 1)] for idx, n in zip(streams, ends, strict=True)
    ]
    sizes = [grid.alphas.size for _, grid in folds]
    rows = np.repeat(np.arange(len(demos)), sizes)
    models = [model for model, _ in folds]
    n_h = models[0].n_human * models[0].n_basis
    increments = stream_increments(
        models[0].basis,
        np.concatenate([grid.alphas / model.duration for model, grid in folds]),
        np.stack([model.mean[:n_h] for model in models])[rows],
        np.stack([model.cov[:n_h, :n_h] for model in models])[rows],
        np.stack([model.noise_var[: model.n_human] for model in models])[rows],
        np.stack([d.t[p] for d, p in zip(demos, pick, strict=True)])[rows],
        np.stack([d.human[p] for d, p in zip(demos, pick, strict=True)])[rows],
    )
    bounds = np.cumsum([0, *sizes])
    return [increments[bounds[m] : bounds[m + 1], :n] for m, n in enumerate(ends)]


def _check_human_moves(demos: Sequence[Demonstration]) -> None:
    """Refuse demonstrations in which every human DoF is constant (nothing to observe)."""
    values = np.concatenate([demo.human for demo in demos])
    span = values.max(axis=0) - values.min(axis=0)
    if (span <= 1e-12 * (1.0 + np.abs(values).max(axis=0))).all():
        raise ValueError(
            "Expected demonstrations in which some human DoF moves, got every human DoF "
            "constant (zero variance): nothing to recognise the task or phase from"
        )


def check_demo_phases(phases: Any, demos: Sequence[Demonstration]) -> list[FloatArray]:
    """Check one increasing phase array in [0, 1] per demonstration, of its length."""
    if not isinstance(phases, Sequence) or len(phases) != len(demos):
        raise ValueError(f"Expected phases as a sequence of {len(demos)} arrays, one per demo")
    out = []
    for m, (z, demo) in enumerate(zip(phases, demos, strict=True)):
        z = check_float_array(z, f"phases[{m}]", ndim=1)
        if z.shape != (demo.n_steps,) or (np.diff(z) < 0).any() or z.min() < 0 or z.max() > 1:
            raise ValueError(
                f"Expected phases[{m}] with shape ({demo.n_steps},), non-decreasing in [0, 1]"
            )
        out.append(z)
    return out
