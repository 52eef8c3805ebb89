"""Matplotlib figures. Functions take ``ax=None`` / ``axes=None`` and return what they drew on."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phasefilter.demos import Demonstration
from phasefilter.promp import TrajectoryDistribution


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


def plot_phase_posterior(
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
