"""Batch smoothing: build a task's graph, solve it by Levenberg-Marquardt, read the posterior.

:func:`smooth` is the front end. The batch smoother is Levenberg-Marquardt with tight
tolerances, started from a forward pass (a :class:`phasefilter.FilterResult`); the posterior
is the Laplace approximation at the MAP, from ``gtsam.Marginals``, and each task's evidence
the Laplace-approximate ``log p(session | task)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_bool, check_choice, check_int, check_scalar
from phasefilter.inference.filter_result import FilterResult
from phasefilter.inference.kalman.bank import KalmanBank
from phasefilter.inference.smoother.factors import (
    clipped_log_rate,
    constant_factor,
    gated_noise,
    graph_keys,
    motion_log_normalizer,
    motion_whitener,
    observation_factor,
    row_segments,
    sample_rows,
    segment_factor,
    suspect_samples,
    unit_noise,
)
from phasefilter.inference.smoother.laplace import joint_marginals, laplace_log_evidence
from phasefilter.inference.smoother.problem import (
    LIKELY,
    Graph,
    TaskProblem,
    gtsam_module,
    make_problem,
)
from phasefilter.inference.smoother.smooth_result import (
    SmoothResult,
    TaskSmooth,
    whitened_task_smooth,
)
from phasefilter.io.session import Session
from phasefilter.model.correlation import DEFAULT_TEMPER_TASKS, evidence_power, task_evidence_time
from phasefilter.model.library import TaskModels
from phasefilter.model.phase_map import log_normalize
from phasefilter.model.promp import InteractionModel

METHODS = ("batch", "fixed-lag", "iterated")
TIMINGS = ("variable", "constant")
DEFAULT_SEGMENT = 20
DEFAULT_LAG = 1.0  # s
# Levenberg-Marquardt: stop when the cost (about 0.5 chi^2) changes by < 1e-9 relative or
# 1e-9 absolute; gtsam's defaults (1e-5) stop short of the MAP on the weight-phase coupling
RELATIVE_TOL = 1e-9
ABSOLUTE_TOL = 1e-9
MAX_ITERATIONS = 200
START_LOG_RATIO = 7.0  # nats: start at grid nodes with >= 1e-3 of the best's posterior
START_RATE_STDS = 6.0  # start log rates within the prior mean +- this many prior stds
START_PHASE_MARGIN = 5.0  # start phases within [-margin, 1 + margin]


def build_graph(
    problem: TaskProblem,
    timing: str = "variable",
    init_states: FloatArray | None = None,
    init_weights_h: FloatArray | None = None,
    alpha: float | None = None,
    segment: int = DEFAULT_SEGMENT,
    noise_log_rates: FloatArray | None = None,
) -> Graph:
    """The factor graph of one task.

    Parameters
    ----------
    problem : TaskProblem
    timing : {"variable", "constant"}
    init_states : array, shape (n_samples, 2), optional
        Initial ``(z, log zdot)`` per sample (variable timing); also where the motion noise
        is evaluated. Default: the prior mean run forward at its rate.
    init_weights_h : array, shape (n_human * n_basis,), optional
        Initial human weights; default the prior mean.
    alpha : float, optional
        Constant timing only: a known temporal scaling (no alpha variable).
    segment : int
        Samples per factor.
    noise_log_rates : array, shape (n_samples - 1,), optional
        Log rates at which each step's motion noise is evaluated (it is then fixed).
        Default the initial states' log rates, clipped to the prior mean
        +- ``NOISE_RATE_SPREAD`` prior stds (a forward filter that has lost a wrong task
        can report rates of e^-10, whose noise would make the system singular).
    """
    gtsam = gtsam_module()
    w_key, x_key, a_key = graph_keys()
    model, n = problem.model, problem.t.size
    graph, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorVector(w_key, np.zeros(problem.rank), unit_noise(problem.rank)))
    eps0 = np.zeros(problem.rank) if init_weights_h is None else problem.eps_of(init_weights_h)
    initial.insert(w_key, eps0)
    log_norm = -0.5 * problem.rank * np.log(2 * np.pi) + problem.log_normalizer()
    if timing == "constant":
        if alpha is None:
            noise = gtsam.noiseModel.Isotropic.Sigma(1, model.alpha_std)
            graph.add(gtsam.PriorFactorVector(a_key, np.array([model.alpha_mean]), noise))
            initial.insert(a_key, np.array([model.alpha_mean]))
            log_norm += -0.5 * np.log(2 * np.pi * model.alpha_std**2)
        a0 = model.alpha_mean if alpha is None else alpha
        suspect = suspect_samples(problem, a0 * problem.t / model.duration, eps0)
        rows = np.flatnonzero(~suspect[problem.rows[0]])
        for chunk in np.array_split(rows, max(1, int(np.ceil(rows.size / (4 * segment))))):
            if chunk.size:
                graph.add(constant_factor(problem, chunk, alpha))
        for sample, rows in sample_rows(problem):
            if suspect[sample]:
                graph.add(
                    constant_factor(problem, rows, alpha, gated_noise(rows.size, problem.gate))
                )
        return Graph(problem, timing, graph, initial, float(log_norm), alpha)
    init_states = prior_path(problem) if init_states is None else np.asarray(init_states, float)
    graph.add(
        gtsam.PriorFactorVector(
            x_key(0), problem.prior_mean, gtsam.noiseModel.Gaussian.Covariance(problem.prior_cov)
        )
    )
    log_norm += -0.5 * np.linalg.slogdet(2 * np.pi * problem.prior_cov)[1]
    if noise_log_rates is None:
        noise_log_rates = clipped_log_rate(problem, init_states[:-1, 1])
    whitener = motion_whitener(problem, np.asarray(noise_log_rates), np.diff(problem.t))
    log_norm += motion_log_normalizer(whitener)
    for i in range(n):
        initial.insert(x_key(i), init_states[i].copy())
    # robust: samples that look like outliers at the start get a gated factor each; the
    # others share Gaussian segments (the same as gated ones while their errors stay small)
    suspect = suspect_samples(problem, init_states[:, 0], eps0)
    own = suspect[problem.rows[0]]
    for states, rows in row_segments(problem, segment):
        rows = rows[~own[rows]]
        if states.size > 1 or rows.size:
            graph.add(segment_factor(problem, states, rows, whitener[states[:-1]]))
    for sample, rows in sample_rows(problem):
        if suspect[sample]:
            graph.add(observation_factor(problem, rows, sample))
    return Graph(problem, timing, graph, initial, float(log_norm), None)


def prior_path(problem: TaskProblem) -> FloatArray:
    """The prior mean run forward at its rate: ``(z, log zdot)`` per sample, shape (n, 2)."""
    rate = np.exp(problem.prior_mean[1])
    return np.stack(
        [
            problem.prior_mean[0] + rate * (problem.t - problem.t[0]),
            np.full(problem.t.size, problem.prior_mean[1]),
        ],
        axis=1,
    )


def optimize(g: Graph, max_iterations: int = MAX_ITERATIONS) -> tuple[Any, int]:
    """Levenberg-Marquardt with tight tolerances; returns (values, iterations)."""
    gtsam = gtsam_module()
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(RELATIVE_TOL)
    params.setAbsoluteErrorTol(ABSOLUTE_TOL)
    params.setMaxIterations(max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(g.graph, g.initial, params)
    values = optimizer.optimize()
    return values, int(optimizer.iterations())


def _task_smooth(
    name: str, g: Graph, values: Any, iterations: int, log_evidence: float
) -> TaskSmooth:
    """Read the MAP and the joint marginals (weights with each anchor) out of gtsam."""
    w_key, x_key, a_key = graph_keys()
    problem = g.problem
    eps = values.atVector(w_key)
    if g.timing == "constant" and g.alpha is not None:
        keys = []
        state_mean = np.array([[g.alpha]])
    else:
        keys = [a_key] if g.timing == "constant" else [x_key(i) for i in range(problem.t.size)]
        state_mean = np.stack([values.atVector(k) for k in keys])
    cov_eps, state_cov, cross_eps = joint_marginals(g, values, keys)
    if not keys:
        state_cov, cross_eps = np.zeros((1, 1, 1)), np.zeros((1, 1, problem.rank))
    return whitened_task_smooth(
        name,
        problem,
        g.timing,
        state_mean,
        state_cov,
        cross_eps,
        eps,
        cov_eps,
        log_evidence,
        iterations,
    )


def smooth_task(
    model: InteractionModel,
    t: FloatArray,
    y: FloatArray,
    *,
    name: str = "task",
    timing: str = "variable",
    alpha: float | None = None,
    init_states: FloatArray | None = None,
    init_weights_h: FloatArray | None = None,
    segment: int = DEFAULT_SEGMENT,
    solver: str = "gtsam",
    **options: Any,
) -> TaskSmooth:
    """Batch-smooth one task's observations (see :func:`smooth`).

    ``solver``: ``"gtsam"`` (Levenberg-Marquardt on the factor graph) or ``"iterated"``
    (the iterated extended Kalman smoother on the same cost, variable timing only,
    :mod:`phasefilter.inference.smoother.iterated`).

    Constant timing with alpha unknown starts Levenberg-Marquardt at every node of the
    alpha grid (:func:`phasefilter.alpha_posterior`) with at least 1e-3 of the best node's
    posterior and keeps the best MAP: the joint posterior of alpha and the weights can have
    near-equal modes a cell apart, and one start finds either.
    """
    problem = make_problem(model, t, y, **options)
    if init_states is not None:  # start inside the plausible region (a diverged filter's not)
        init_states = np.array(init_states, dtype=np.float64)
        spread = START_RATE_STDS * np.sqrt(problem.prior_cov[1, 1])
        centre = problem.prior_mean[1]
        init_states[:, 1] = np.clip(init_states[:, 1], centre - spread, centre + spread)
        init_states[:, 0] = np.clip(init_states[:, 0], -START_PHASE_MARGIN, 1 + START_PHASE_MARGIN)
    if solver == "iterated":
        return _iterated_task(name, problem, init_states, init_weights_h)
    g = build_graph(problem, timing, init_states, init_weights_h, alpha, segment)
    if timing == "constant" and alpha is None:
        best = None
        for start in _grid_modes(model, t, y):
            g.initial.update(graph_keys()[2], np.array([start]))
            values, iterations = optimize(g)
            if best is None or g.graph.error(values) < g.graph.error(best[0]):
                best = (values, iterations)
        values, iterations = best
    else:
        values, iterations = optimize(g)
    return _task_smooth(name, g, values, iterations, laplace_log_evidence(g, values))


def _iterated_task(
    name: str,
    problem: TaskProblem,
    init_states: FloatArray | None,
    init_weights_h: FloatArray | None,
) -> TaskSmooth:
    """One task by the iterated extended Kalman smoother, as a :class:`TaskSmooth`."""
    from phasefilter.inference.smoother.iterated import IteratedSmoother

    states = prior_path(problem) if init_states is None else init_states
    eps = np.zeros(problem.rank) if init_weights_h is None else problem.eps_of(init_weights_h)
    sol = IteratedSmoother(problem, states, eps).solve()
    return whitened_task_smooth(
        name,
        problem,
        "variable",
        sol.states,
        sol.state_cov,
        sol.cross_eps,
        sol.eps,
        sol.cov_eps,
        sol.log_evidence,
        sol.iterations,
    )


def _grid_modes(model: InteractionModel, t: FloatArray, y: FloatArray) -> FloatArray:
    """Start alphas: grid nodes within ``START_LOG_RATIO`` of the grid posterior's best."""
    from phasefilter.inference.grid.posterior import alpha_posterior

    post = alpha_posterior(model, t, y)
    return post.alphas[post.log_prob >= post.log_prob.max() - START_LOG_RATIO]


def _as_library(library_or_model: TaskModels | InteractionModel) -> TaskModels:
    if isinstance(library_or_model, TaskModels):
        return library_or_model
    if isinstance(library_or_model, InteractionModel):
        return TaskModels({"task": library_or_model})
    raise TypeError(
        "Expected library_or_model as a TaskLibrary or an InteractionProMP, got "
        f"{type(library_or_model).__name__}"
    )


def smooth(
    library_or_model: TaskModels | InteractionModel,
    session: Session | FilterResult,
    method: str = "batch",
    *,
    lag: float = DEFAULT_LAG,
    timing: str = "variable",
    alpha: float | None = None,
    segment: int = DEFAULT_SEGMENT,
    progress: bool = False,
    tasks: str | Sequence[str] = "likely",
    **options: Any,
) -> SmoothResult:
    """Smooth a recorded session under every task: task, phase over time, weights, robot.

    Parameters
    ----------
    library_or_model : TaskModels or InteractionModel
        A single model is smoothed as a one-task library named ``"task"``.
    session : Session or FilterResult
        A recorded session (times in seconds since onset, >= 0, the library's human DoFs,
        NaN = not seen), or a forward pass over one (:func:`phasefilter.filter_session`
        with any estimator), which the smoother then starts from instead of running the
        Kalman filter itself.
    method : {"batch", "fixed-lag", "iterated"}
        ``"batch"``: Levenberg-Marquardt over the whole session, initialised from the
        forward pass; tasks compared by their Laplace-approximate evidence (raised to the
        samples' evidence power, as the filters' task scores, unless ``temper_tasks=False``).
        ``"iterated"``: the same MAP, posterior and evidence by the iterated extended
        Kalman smoother (Gauss-Newton by Kalman filter + RTS passes; variable timing; needs
        no gtsam).
        ``"fixed-lag"``: every sample's timing as :class:`FixedLagSmoother` knew it ``lag``
        seconds after it (its weight-timing correlation dropped), the weights from the
        last update and the task probabilities of the forward Kalman filter.
    lag : float
        Fixed-lag window (s).
    timing : {"variable", "constant"}
        A phase state per sample (speed may change, unknown onset) or the paper's single
        alpha (batch only).
    alpha : float, optional
        ``timing="constant"``: a known alpha (the phase is then known).
    segment : int
        Samples per gtsam factor (speed only; the result does not depend on it).
    progress : bool
        Progress bar over tasks.
    tasks : "likely", "all" or sequence of str
        Which tasks to smooth (batch): ``"likely"`` (default) those whose forward probability
        after the last sample is at least :data:`LIKELY` (the rest cannot win and only cost
        time), ``"all"``, or the named ones. A task left out, or whose optimisation fails
        twice (started from the forward pass, then from the prior), gets evidence ``-inf``
        and its reason in ``result.failures`` (with a warning for a failure); it never takes
        the call down.
    **options
        ``onset_std``, ``rate_noise``, ``rate_std``, ``gate``, ``temper_tasks``: as for the
        Kalman filter. The
        ``gate`` (default :data:`phasefilter.inference.robust.DEFAULT_GATE`; 0 switches it
        off) also acts in the graph: a sample that looks like an outlier at the start values
        gets a factor of its own under gtsam's truncated least squares at the gate's
        chi-square radius, so a spike weighs nothing (as if not seen), while plausible errors
        stay exactly Gaussian.

    Returns
    -------
    SmoothResult
    """
    from phasefilter.inference.run import filter_session

    library = _as_library(library_or_model)
    method = check_choice(method, "method", METHODS)
    timing = check_choice(timing, "timing", TIMINGS)
    segment = check_int(segment, "segment", minimum=1)
    lag = check_scalar(lag, "lag", minimum=0.0, strict_min=True)
    if alpha is not None:
        if timing != "constant":
            raise ValueError("Expected alpha only with timing='constant' (a known alpha)")
        alpha = check_scalar(alpha, "alpha", minimum=0.0, strict_min=True)
    if method != "batch" and timing != "variable":
        raise ValueError(f"Expected timing='variable' with method={method!r}")
    unknown = set(options) - set(KalmanBank.option_names)
    if unknown:
        raise TypeError(
            f"Unexpected options {sorted(unknown)}; smooth takes {list(KalmanBank.option_names)}"
        )
    if isinstance(session, FilterResult):
        forward = session
        if forward.names != library.names:
            raise ValueError(
                f"Expected a forward pass over the library's tasks {list(library.names)}, got "
                f"{list(forward.names)}"
            )
        session = Session(forward.t, forward.y)
    else:
        forward = filter_session(library, session, "kalman", **options)  # validates it
    if session.n_samples == 0 or not np.isfinite(session.y).any():
        raise ValueError("Expected a session with at least one observed sample")
    if method == "fixed-lag":
        from phasefilter.inference.smoother.fixed_lag import smooth_fixed_lag

        if not isinstance(tasks, str):
            raise ValueError("Expected tasks='likely' or 'all' with method='fixed-lag'")
        return smooth_fixed_lag(library, session, lag, forward, progress, options, tasks)
    names = library.names
    chosen, failures = _chosen_tasks(tasks, names, forward)
    done = {}
    steps = [(k, name) for k, name in enumerate(names) if name in chosen]
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="smoothing", unit="task")
    temper = check_bool(options.pop("temper_tasks", DEFAULT_TEMPER_TASKS), "temper_tasks")
    for k, name in steps:
        settings = dict(name=name, timing=timing, alpha=alpha, segment=segment, **options)
        settings["solver"] = "iterated" if method == "iterated" else "gtsam"
        starts = (
            (forward.timing_path(k, library[name].duration), forward.final_human_weights(k)),
            (None, None),  # the prior: a forward filter that lost a wrong task misleads
        )
        reasons = []
        for init_states, init_weights_h in starts:
            try:
                done[name] = smooth_task(
                    library[name],
                    session.t,
                    session.y,
                    init_states=init_states,
                    init_weights_h=init_weights_h,
                    **settings,
                )
                break
            except (ValueError, RuntimeError) as exc:
                reasons.append(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        else:
            failures[name] = "the optimisation failed: " + "; then from the prior: ".join(reasons)
            warnings.warn(f"Smoothing {name!r}: {failures[name]}", UserWarning, stacklevel=2)
    if not done:
        raise ValueError(f"Expected at least one task to smooth; {failures}")
    evidence = np.array([done[n].log_evidence if n in done else -np.inf for n in names])
    # raised to the samples' evidence power, as the filters' scores (SPEC 9; 1 untempered)
    tau = task_evidence_time(tuple(library[n] for n in names), temper)
    power = evidence_power(session.t, ~np.isnan(session.y), tau)
    evidence = np.where(np.isfinite(evidence), power * evidence, -np.inf)
    return SmoothResult(
        names,
        method,
        timing,
        done,
        log_normalize(evidence + library.log_prior),
        session,
        failures,
    )


def _chosen_tasks(
    tasks: str | Sequence[str], names: tuple[str, ...], forward: FilterResult
) -> tuple[set[str], dict[str, str]]:
    """The task names to smooth and the reasons of the others."""
    if isinstance(tasks, str):
        check_choice(tasks, "tasks", ("likely", "all"))
        if tasks == "all":
            return set(names), {}
        final = np.exp(forward.log_probabilities[-1])
        chosen = {n for n, p in zip(names, final, strict=True) if p >= LIKELY}
        chosen.add(names[int(np.argmax(final))])
        skipped = {
            n: f"left out: forward probability {p:.2g} < {LIKELY:g} (tasks='all' smooths it)"
            for n, p in zip(names, final, strict=True)
            if n not in chosen
        }
        return chosen, skipped
    unknown = [n for n in tasks if n not in names]
    if unknown or not list(tasks):
        raise ValueError(f"Expected tasks from {list(names)}, got {list(tasks)}")
    return set(tasks), {n: "left out: not in tasks=" for n in names if n not in tasks}
