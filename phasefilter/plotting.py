"""Matplotlib figures. Functions take ``ax=None`` / ``axes=None`` and return what they drew on."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter._core.deprecation import renamed_function
from phasefilter.model.demonstration import Demonstration
from phasefilter.model.posterior import TrajectoryDistribution


def _pyplot() -> Any:
    import matplotlib.pyplot as plt

    return plt


def plot_bands(
    dist: TrajectoryDistribution,
    truth: Demonstration | None = None,
    *,
    part: str = "robot",
    labels: Sequence[str] | None = None,
    t_obs: ArrayLike | None = None,
    y_obs: ArrayLike | None = None,
    k: float = 2.0,
    axes: Any = None,
    color: str = "C0",
    label: str = "prediction",
) -> Any:
    """Mean and ``+/- k`` sigma band of each DoF against time, one panel per DoF.

    Parameters
    ----------
    dist : TrajectoryDistribution
    truth : Demonstration, optional
        Drawn as a black line (the part named by ``part``).
    part : {"robot", "human", "all"}
    labels : sequence of str, optional
        Panel titles.
    t_obs, y_obs : array_like, optional
        Observed human samples, drawn as dots on the human panels.
    axes : array of matplotlib Axes, optional
        One per DoF; created when None.

    Returns
    -------
    array of Axes
    """
    plt = _pyplot()
    view = {"robot": dist.robot, "human": dist.human, "all": dist}[part]
    n = view.mean.shape[1]
    if axes is None:
        cols = min(n, 4)
        rows = int(np.ceil(n / cols))
        _, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    axes = np.asarray(axes).ravel()
    lower, upper = view.band(k)
    for d in range(n):
        ax = axes[d]
        ax.fill_between(view.t, lower[:, d], upper[:, d], color=color, alpha=0.25, lw=0)
        ax.plot(view.t, view.mean[:, d], color=color, lw=1.5, label=label)
        if truth is not None:
            ref = {"robot": truth.robot, "human": truth.human, "all": truth.dofs}[part]
            ax.plot(truth.t, ref[:, d], color="k", lw=1.0, label="truth")
        if (
            t_obs is not None
            and y_obs is not None
            and part in ("human", "all")
            and d < dist.n_human
        ):
            ax.plot(
                np.asarray(t_obs), np.asarray(y_obs)[:, d], "o", color="C3", ms=3, label="observed"
            )
        ax.set_title(labels[d] if labels is not None else f"{part} DoF {d}", fontsize=9)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[n:]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best")
    return axes


def plot_probabilities(probabilities: Mapping[str, float], ax: Any = None) -> Any:
    """Horizontal bar chart of task probabilities. Returns the Axes."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 0.5 + 0.4 * len(probabilities)))
    names = list(probabilities)
    values = [probabilities[name] for name in names]
    ax.barh(names, values, color=["C2" if v == max(values) else "C7" for v in values])
    ax.set_xlim(0, 1)
    ax.set_xlabel("p(task | observations)")
    return ax


def plot_alpha_posterior(
    alphas: ArrayLike, prob: ArrayLike, true_alpha: float | None = None, ax: Any = None
) -> Any:
    """Stem plot of an alpha posterior on its grid, with the true alpha if known."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 2.5))
    ax.stem(np.asarray(alphas), np.asarray(prob), basefmt=" ")
    if true_alpha is not None:
        ax.axvline(true_alpha, color="k", ls="--", lw=1, label="true alpha")
        ax.legend(fontsize=7)
    ax.set_xlabel("alpha (temporal scaling)")
    ax.set_ylabel("posterior")
    return ax


def plot_timeline(
    t: ArrayLike,
    probabilities: ArrayLike,
    names: Sequence[str],
    phase: ArrayLike | None = None,
    events: Mapping[str, float] | None = None,
    axes: Any = None,
) -> Any:
    """Task probabilities (and the phase of the best task) against time.

    Parameters
    ----------
    t : array_like, shape (n_steps,)
    probabilities : array_like, shape (n_steps, n_tasks)
    names : sequence of str, length n_tasks
    phase : array_like, shape (n_steps,), optional
    events : mapping label -> time (s), optional
        Drawn as vertical lines (e.g. when the arm started, when the handover happened).
    axes : two Axes, optional

    Returns
    -------
    array of Axes
    """
    plt = _pyplot()
    rows = 2 if phase is not None else 1
    if axes is None:
        _, axes = plt.subplots(rows, 1, figsize=(7, 2.3 * rows), sharex=True, squeeze=False)
    axes = np.asarray(axes).ravel()
    t = np.asarray(t)
    probs = np.asarray(probabilities)
    for k, name in enumerate(names):
        axes[0].plot(t, probs[:, k], label=name, lw=1.5)
    axes[0].set_ylabel("p(task)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=7, loc="center right")
    if phase is not None:
        axes[1].plot(t, np.asarray(phase), color="k", lw=1.5)
        axes[1].set_ylabel("phase of best task")
        axes[1].set_ylim(-0.02, 1.05)
    for ax in axes[:rows]:
        for n, (label, when) in enumerate((events or {}).items()):
            if np.isfinite(when):
                ax.axvline(when, color=f"C{n + 4}", ls="--", lw=1, label=label)
    if events:
        axes[rows - 1].legend(fontsize=7, loc="lower right")
    axes[rows - 1].set_xlabel("time since onset [s]")
    return axes


def plot_smoothing(result: Any, filtered: Any = None, n_joints: int = 3) -> Any:
    """A smoothed session at a glance: phase band, task posterior, robot bands.

    Parameters
    ----------
    result : phasefilter.inference.smoother.SmoothResult
    filtered : phasefilter.FilterResult, optional
        The online filter over the same session: its causal phase (best task) and final
        task probabilities are drawn for comparison.
    n_joints : int
        Robot joints drawn (the first ones), against the recorded joints if the session
        holds them.

    Returns
    -------
    matplotlib Figure
    """
    plt = _pyplot()
    session = result.session
    task = result.task
    k = result.names.index(task)
    t = np.linspace(0.0, max(session.duration, 1e-6), 300)
    fig = plt.figure(figsize=(10, 6.5))
    grid = fig.add_gridspec(2, max(n_joints, 2), height_ratios=(1.2, 1.0))
    ax_phase = fig.add_subplot(grid[0, :-1])
    z, z_std = result.phase(t)
    ax_phase.fill_between(t, z - 2 * z_std, z + 2 * z_std, color="C0", alpha=0.25, lw=0)
    ax_phase.plot(t, z, color="C0", lw=1.8, label=f"smoothed ({result.method}), +-2 std")
    if filtered is not None:
        ax_phase.plot(
            filtered.t,
            filtered.phase_mean[:, k],
            color="C3",
            lw=1.0,
            label="online filter (causal)",
        )
    seen = np.isfinite(session.y).any(axis=1)
    ax_phase.plot(
        session.t[seen], np.full(seen.sum(), -0.04), "|", color="0.4", ms=4, label="samples seen"
    )
    ax_phase.set_ylim(-0.08, 1.08)
    ax_phase.set_ylabel(f"phase of {task}")
    ax_phase.set_xlabel("time since onset [s]")
    ax_phase.legend(fontsize=7, loc="upper left")
    ax_prob = fig.add_subplot(grid[0, -1])
    x = np.arange(len(result.names))
    ax_prob.bar(x - 0.2, list(result.probabilities.values()), 0.4, label="smoothed")
    if filtered is not None:
        ax_prob.bar(x + 0.2, np.exp(filtered.log_probabilities[-1]), 0.4, label="online, end")
    ax_prob.set_xticks(x, [n.replace("_", "\n") for n in result.names], fontsize=7)
    ax_prob.set_ylim(0, 1.05)
    ax_prob.set_ylabel("p(task | session)")
    ax_prob.legend(fontsize=7)
    dist = result.predict(t).robot
    for j in range(min(n_joints, dist.mean.shape[1])):
        ax = fig.add_subplot(grid[1, j])
        lo, hi = dist.band(2.0)
        ax.fill_between(t, lo[:, j], hi[:, j], color="C2", alpha=0.3, lw=0)
        ax.plot(t, dist.mean[:, j], color="C2", lw=1.5, label="smoothed robot")
        if session.robot is not None:
            ax.plot(session.t, session.robot[:, j], "k--", lw=1, label="recorded")
        ax.set_title(f"robot joint {j}", fontsize=8)
        ax.set_xlabel("time [s]", fontsize=8)
        if j == 0:
            ax.set_ylabel("rad")
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


#: The former name of :func:`plot_alpha_posterior`, with a warning.
plot_phase_posterior = renamed_function(plot_alpha_posterior, "plot_phase_posterior")
