"""What flows through the live service: input events, and one output per input sample.

A :class:`~phasefilter.live.sources.Source` yields :class:`Sample` and :class:`Marker` events
stamped on the service's clock (LSL's ``local_clock``, seconds, the remote clock offset
already corrected); the :class:`~phasefilter.live.service.Service` turns each sample into
one :class:`Output`, which every :class:`~phasefilter.live.sinks.Sink` receives in input order.

:func:`belief_channels` and :func:`belief_row` fix the flat layout of a belief (an LSL
outlet's channels); :func:`belief_body` and :func:`robot_body` the JSON messages (Foxglove,
MCAP), whose schemas extend those of :func:`phasefilter.io.formats.write_beliefs_mcap`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter.inference.belief import Belief
from phasefilter.io.formats import ROBOT_SCHEMA, belief_message, belief_schema

#: The per-task quantities of a belief, in the order of the channels and JSON fields.
PER_TASK = ("probability", "phase", "phase_std", "alpha", "alpha_std")
#: The leading channels of a belief row (then PER_TASK per task).
HEAD = ("t", "lag", "started", "trial", "n_outliers", "n_samples")


@dataclass(frozen=True, slots=True)
class Sample:
    """One input sample.

    Attributes
    ----------
    stamp : float
        When it was measured, on the service's clock (s; LSL ``local_clock`` for LSL).
    values : array, shape (n_channels,)
        The human DoFs (NaN = occluded).
    """

    stamp: float
    values: FloatArray


@dataclass(frozen=True, slots=True)
class Marker:
    """One event-stream marker (e.g. "reset": a new trial starts at ``stamp``)."""

    stamp: float
    text: str


@dataclass(frozen=True, slots=True)
class Header:
    """What every sink learns once, before the first output.

    Attributes
    ----------
    names : tuple of str
        The task names, in the order of every per-task field.
    n_human, n_robot : int
        DoFs of a sample and of a robot command.
    horizon : array, shape (n_steps,)
        Seconds after each sample at which the robot command is predicted (the first is the
        next control step).
    method : str
        The estimator.
    source : str
        What the samples come from (e.g. ``lsl:mocap``).
    """

    names: tuple[str, ...]
    n_human: int
    n_robot: int
    horizon: FloatArray
    method: str
    source: str


@dataclass(frozen=True, slots=True)
class Output:
    """The service's answer to one input sample.

    Attributes
    ----------
    stamp : float
        The input sample's stamp (s, service clock): outputs carry their input's time.
    t : float
        Seconds since the trial's detected onset; NaN while the person is still at rest.
    trial : int
        Trial number, from 1; a reset (marker or :meth:`Service.reset`) starts the next.
    status : str
        ``"rest"`` (before the onset: the belief is the prior), ``"filtered"`` (the filter took
        the sample), ``"rejected"`` (the filter refused it, ``reason`` says why; its belief
        is unchanged), ``"skipped"`` (the service ran ``max_lag`` behind the stream and
        answered with its latest belief).
    y : array, shape (n_human,)
        The sample as received.
    belief : Belief
        The filter's belief after this sample.
    robot : array, shape (n_steps, n_robot)
        Predicted robot joint means at ``t + horizon`` (``horizon`` after the onset while at
        rest): ``robot[0]`` is the next command.
    lag : float
        Seconds from the sample's stamp to the end of its processing (how far the service
        runs behind the stream).
    table : array, shape (n_tasks, 5)
        The belief's per-task numbers, columns ``PER_TASK`` (computed once for every sink).
    reason : str
        Why a sample was rejected ("" otherwise).
    received : float
        The service's clock when the sample was read (s); NaN if not known.
    """

    stamp: float
    t: float
    trial: int
    status: str
    y: FloatArray
    belief: Belief
    robot: FloatArray
    lag: float
    table: FloatArray
    reason: str = ""
    received: float = float("nan")

    @property
    def transport_stamp(self) -> float:
        """The time to send this output at (s): the input's stamp, else when it was read.

        A rejected sample whose stamp is not a number still gets its output, in order.
        """
        if math.isfinite(self.stamp):
            return self.stamp
        return self.received if math.isfinite(self.received) else 0.0

    @property
    def started(self) -> bool:
        """Whether the trial's onset has been detected."""
        return self.status != "rest"

    def __repr__(self) -> str:
        task = self.belief.task
        reason = f", reason={self.reason!r}" if self.reason else ""
        return (
            f"Output(trial={self.trial}, {self.status}, t={self.t:.4g} s, task={task!r} "
            f"(p={self.belief.probabilities[task]:.3g}), lag={1e3 * self.lag:.2f} ms{reason})"
        )


def belief_channels(names: tuple[str, ...]) -> list[str]:
    """Labels of the flat belief row: ``HEAD``, then ``<quantity>_<task>`` task by task."""
    return list(HEAD) + [f"{q}_{n}" for n in names for q in PER_TASK]


def robot_channels(n_steps: int, n_robot: int) -> list[str]:
    """Labels of the flat robot row: ``q<j>_step<i>``, step-major (step 0 first)."""
    return [f"q{j}_step{i}" for i in range(n_steps) for j in range(n_robot)]


def task_table(belief: Belief) -> FloatArray:
    """Array, shape (n_tasks, 5): PER_TASK of every task of ``belief``."""
    names = belief.names
    p = np.exp(belief.log_probabilities)
    alpha = belief.alpha
    rows = []
    for k, name in enumerate(names):
        z = belief.phase(task=name)
        rows.append([p[k], z.value, z.std, alpha[name].value, alpha[name].std])
    return np.array(rows, dtype=np.float64)


def belief_row(out: Output) -> FloatArray:
    """The flat belief of ``out``, laid out as :func:`belief_channels`."""
    head = [out.t, out.lag, float(out.started), out.trial, out.belief.n_outliers]
    return np.concatenate([head, [out.belief.n_samples], out.table.ravel()])


def belief_body(out: Output) -> dict[str, Any]:
    """The JSON belief of ``out``: the recorded-run message plus the live fields."""
    body = belief_message(out.belief.names, out.t, *out.table.T)
    body.update(
        {
            "stamp": out.stamp,
            "trial": out.trial,
            "status": out.status,
            "lag": out.lag,
            "n_outliers": out.belief.n_outliers,
            "n_samples": out.belief.n_samples,
        }
    )
    return body


def robot_body(out: Output, horizon: FloatArray) -> dict[str, Any]:
    """The JSON robot command of ``out``: the next joints and the short horizon."""
    return {
        "t": out.t,
        "stamp": out.stamp,
        "task": out.belief.task,
        "joints": out.robot[0].tolist(),
        "horizon_s": horizon.tolist(),
        "horizon": out.robot.tolist(),
    }


def live_belief_schema(names: tuple[str, ...]) -> dict[str, Any]:
    """JSON schema of :func:`belief_body`."""
    schema = belief_schema(list(names))
    schema["properties"].update(
        {
            "stamp": {"type": "number", "description": "input sample's time, LSL clock (s)"},
            "trial": {"type": "integer"},
            "status": {"type": "string", "enum": ["rest", "filtered", "rejected"]},
            "lag": {"type": "number", "description": "processing lag behind the stream (s)"},
            "n_outliers": {"type": "integer"},
            "n_samples": {"type": "integer"},
        }
    )
    return schema


def live_robot_schema() -> dict[str, Any]:
    """JSON schema of :func:`robot_body`."""
    props = dict(ROBOT_SCHEMA["properties"])
    props.update(
        {
            "stamp": {"type": "number"},
            "horizon_s": {"type": "array", "items": {"type": "number"}},
            "horizon": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        }
    )
    return {"type": "object", "title": "phasefilter.RobotCommand", "properties": props}


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
