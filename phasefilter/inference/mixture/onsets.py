"""The onset as a latent variable of the mixture: a waiting component that spawns slots.

The mixture's version of the grid's change point (:mod:`phasefilter.inference.grid.onsets`, whose
:class:`~phasefilter.inference.grid.onsets.OnsetPrior` it shares). Per task one *waiting*
component holds the person at rest: its phase is 0 with no spread and does not move, its
log rate keeps the task's prior (the rest says nothing about the speed of a movement that
has not begun), and its human weights learn the start pose from the samples. It carries
the prior mass of every onset not yet passed. As the clock passes a lattice point it hands
the share ``h = 1 - exp(-step / mean)`` of its mass to a new *slot*: per motion model a
component at each of ``SLOT_NODES`` alpha nodes spread over the task's grid (each with the
rate variance of its cell), with the waiting component's weights. The clock's own onset has
every node of the grid.

The count stays bounded: each component is pruned by the mixture's own rule (its weight
``prune`` nats below its task's best), the waiting component too once the movement is under
way (no slot is spawned for that task afterwards), and a task keeps the ``MAX_SLOTS`` slots
of most mass (always its best component's and the clock's own onset).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phasefilter._core.types import FloatArray, IntArray
from phasefilter.inference.grid.nodes import AlphaGrid
from phasefilter.inference.grid.onsets import OnsetPrior
from phasefilter.inference.grid.slots import coarse_log_prior
from phasefilter.inference.mixture.state import MixtureState, Spawned

#: Onset lattice step of the mixture (s). Coarser than the grid's 0.1 s: a component's phase
#: is a Gaussian the samples move, so it need not sit on the true onset to follow it.
DEFAULT_STEP = 0.3
#: Most onset slots a task keeps (the waiting component not counted).
MAX_SLOTS = 4
#: Alpha nodes of a late onset's slot (of the grid's ``n_alpha``), each with the rate
#: variance of its wider cell: the rest says nothing about the speed, and the components'
#: rates move with the samples once the person does. More do not help: on the calibration's
#: warped and streaming trials (30 each, seed 2) 3 / 5 / 9 nodes gave mean phase errors
#: 0.0203 / 0.0199 / 0.0197 and 0.0216 / 0.0208 / 0.0209, coverage 0.956-0.967.
SLOT_NODES = 3
#: A waiting component's onset (never passed).
WAITING = np.inf


@dataclass(frozen=True, slots=True)
class Seeds:
    """What a new slot holds: per task its onset-0 components' timing and prior mass.

    All arrays have shape (n_seeds,), grouped by task.

    Attributes
    ----------
    task : array of int
    log_rate, log_rate_var : arrays
        Each seed's ``log zdot`` and its variance.
    rate_noise : array
        Its motion model's rate noise (1/s; 0: constant speed).
    log_prior : array
        Its prior log mass within an onset (alpha node and motion model).
    """

    task: IntArray
    log_rate: FloatArray
    log_rate_var: FloatArray
    rate_noise: FloatArray
    log_prior: FloatArray


def seed_components(
    grids: Sequence[AlphaGrid],
    durations: FloatArray,
    rate_prior: FloatArray,
    rate_noise: FloatArray,
    spread: bool,
    nodes: IntArray | None = None,
) -> Seeds:
    """Per task a component per alpha node and motion model, at phase 0.

    Parameters
    ----------
    grids : sequence of AlphaGrid, one per task
    durations : array, shape (n_tasks,)
        The tasks' nominal durations ``D_nom`` (s).
    rate_prior : array, shape (n_tasks, 2)
        Mean and variance of each task's ``log zdot`` prior (a lone node takes it whole).
    rate_noise : array, shape (n_tasks, n_motions)
        The motion models' rate noise (1/s), each model an equal share of the mass.
    spread : bool
        Each node's ``log zdot`` variance is that of a uniform over its cell (False: 0).
    nodes : array of int, optional
        Only these alpha nodes (each with the prior mass of the nodes nearest to it and the
        width of its coarser cell); default every node.
    """
    rows = []
    for k, grid in enumerate(grids):
        alphas, log_prior = grid.alphas, grid.log_prior
        if nodes is not None and nodes.size < alphas.size:
            alphas, log_prior = alphas[nodes], coarse_log_prior(log_prior[None], nodes)[0]
        log_alpha = np.log(alphas)
        gaps = np.diff(log_alpha)
        cell = np.zeros(log_alpha.size)
        if spread and gaps.size:
            cell = np.concatenate([[gaps[0]], 0.5 * (gaps[1:] + gaps[:-1]), [gaps[-1]]])
        for i in range(alphas.size):
            if alphas.size > 1:
                rate, rate_var = float(log_alpha[i] - np.log(durations[k])), cell[i] ** 2 / 12.0
            else:  # one speed hypothesis: the Kalman filter's whole rate prior
                rate, rate_var = rate_prior[k]
            for q in rate_noise[k]:
                rows.append((k, rate, rate_var, q, log_prior[i] - np.log(rate_noise.shape[1])))
    task, rate, var, q, log_mass = (np.array(col) for col in zip(*rows, strict=True))
    return Seeds(task.astype(np.intp), rate, var, q, log_mass)


def waiting_components(rate_prior: FloatArray, aligned: float) -> Seeds:
    """Per task its waiting component, at phase 0 with no spread (set by the caller).

    Its ``log zdot`` is the task's prior (``rate_prior``, shape (n_tasks, 2): mean and
    variance), it has no rate noise, and it holds the mass ``1 - aligned`` of every later
    onset.
    """
    n_tasks = rate_prior.shape[0]
    return Seeds(
        np.arange(n_tasks),
        rate_prior[:, 0].copy(),
        rate_prior[:, 1].copy(),
        np.zeros(n_tasks),
        np.full(n_tasks, np.log1p(-aligned)),
    )


def spawn(
    state: MixtureState, t: float, prior: OnsetPrior, seeds: Seeds, onset_std: float
) -> Spawned | None:
    """The slots of the lattice points passed up to ``t`` (None: none passed or none waits).

    Parameters
    ----------
    state : MixtureState
        With a latent onset (``state.onset``; ``inf`` marks the waiting components).
    t : float
        The clock now (s).
    prior : OnsetPrior
    seeds : Seeds
    onset_std : float
        Phase spread of a new component at its onset.
    """
    mean, cov, log_weight, task = state.mean, state.cov, state.log_weight, state.task
    timing_weight, onset, next_onset = state.timing_weight, state.onset, state.next_onset
    if t < next_onset:
        return None
    waiting = np.flatnonzero(np.isinf(onset))
    if waiting.size == 0:
        return None
    n_passed = int(np.floor((t - next_onset) / prior.step + 1e-9)) + 1
    passed = next_onset + prior.step * np.arange(n_passed)
    keep = np.arange(n_passed)[-MAX_SLOTS:]  # the older ones' mass is left out
    log_h, log_stay = prior.log_hazard
    rows = []  # (waiting row, onset index, seed row)
    for w in waiting:
        members = np.flatnonzero(seeds.task == task[w])
        for j in keep:
            rows.extend((w, j, s) for s in members)
    source, step, seed = (np.array(col, dtype=np.intp) for col in zip(*rows, strict=True))
    t0 = passed[step]
    n = source.size
    new_mean = np.empty((n, mean.shape[1]))
    new_mean[:, 1] = seeds.log_rate[seed]
    new_mean[:, 0] = np.exp(new_mean[:, 1]) * (t - t0)
    new_mean[:, 2:] = mean[source, 2:]
    new_cov = np.zeros((n,) + cov.shape[1:])
    new_cov[:, 0, 0] = onset_std**2
    new_cov[:, 1, 1] = seeds.log_rate_var[seed]
    new_cov[:, 2:, 2:] = cov[source, 2:, 2:]
    shift = step * log_stay + log_h + seeds.log_prior[seed]
    return Spawned(
        new_mean,
        new_cov,
        log_weight[source] + shift,
        None if timing_weight is None else timing_weight[source] + shift,
        task[source],
        seeds.rate_noise[seed],
        t0,
        source,
        n_passed * log_stay,
        next_onset + n_passed * prior.step,
    )


def slot_cap(
    task: IntArray, onset: FloatArray, within: FloatArray, keep: NDArray[np.bool_]
) -> None:
    """Keep (in place) at most :data:`MAX_SLOTS` onset slots per task, those of most mass.

    A slot is a task's components of one onset. A task's best component's slot and its
    onset-0 slot always stay; the waiting component is not counted.

    Parameters
    ----------
    task : array of int, shape (n_components,)
    onset : array, shape (n_components,)
    within : array, shape (n_components,)
        The components' log weights within their task.
    keep : array of bool, shape (n_components,)
        The components kept so far; slots beyond the cap are cleared from it.
    """
    started = keep & np.isfinite(onset)
    if np.unique(onset[started]).size <= MAX_SLOTS:  # no task can hold more (most samples)
        return
    for k in np.unique(task[started]):
        rows = np.flatnonzero(started & (task == k))
        onsets, inverse = np.unique(onset[rows], return_inverse=True)
        if onsets.size <= MAX_SLOTS:
            continue
        mass = np.full(onsets.size, -np.inf)
        np.logaddexp.at(mass, inverse, within[rows])
        mass[onsets == 0.0] = np.inf
        members = np.flatnonzero(task == k)
        best = members[np.argmax(within[members])]
        if np.isfinite(onset[best]):
            mass[np.searchsorted(onsets, onset[best])] = np.inf
        evicted = np.argsort(-mass, kind="stable")[MAX_SLOTS:]
        keep[rows[np.isin(inverse, evicted)]] = False


def implied_onsets(state: MixtureState, rows: IntArray) -> FloatArray:
    """Where each component's mean phase, at its mean rate, was 0: ``t - z / zdot`` (s).

    A waiting component gives ``inf``; a phase still negative (fixed delays), a future onset.
    """
    z, rate = state.mean[rows, 0], np.exp(state.mean[rows, 1])
    onset = state.t - z / rate
    if state.onset is not None:
        onset[np.isinf(state.onset[rows])] = np.inf
    return onset
