"""Recordings from motion capture and robot logs in, beliefs out (C3D, MCAP).

Optional dependencies (``pip install "phasefilter[formats]"``): ``c3d`` for C3D files,
``mcap`` for MCAP files, ``mcap-ros2-support`` for ROS 2 messages in them. Each is imported
only by the function that needs it.

- :func:`read_c3d_marker`: one marker's trajectory (e.g. a wrist marker) from a C3D motion
  capture file, in metres, with the frames where the marker was not seen as NaN;
- :func:`read_mcap_positions`: a topic of positions from an MCAP file, JSON-encoded (fields
  ``x, y, z``, a ``position`` object with them, or a list ``position``) or a ROS 2 bag's
  ``geometry_msgs`` Point / PointStamped / Pose / PoseStamped (``mcap-ros2-support``), as a
  :class:`phasefilter.Session`;
- :func:`write_beliefs_mcap`: the beliefs of an online-filter run (task probabilities, phase
  and alpha of every task with their stds, the predicted robot joints) as JSON messages with
  JSON schemas on ``/phasefilter/belief`` and ``/phasefilter/robot``, so a session can be
  replayed and inspected in Foxglove; :func:`read_beliefs_mcap` reads them back.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from phasefilter._core import archive
from phasefilter._core.types import FloatArray
from phasefilter.io.session import Session

BELIEF_TOPIC = "/phasefilter/belief"
ROBOT_TOPIC = "/phasefilter/robot"
_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def _require(module: str, extra: str = "formats") -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(
            f'{module} is needed here; install it with pip install "phasefilter[{extra}]"',
            name=module,
        ) from exc


def read_c3d_marker(path: str | os.PathLike[str], marker: str) -> tuple[FloatArray, FloatArray]:
    """One marker's trajectory from a C3D file.

    Parameters
    ----------
    path : path-like
    marker : str
        The marker's label (``POINT:LABELS``), compared without surrounding blanks.

    Returns
    -------
    t : array, shape (n_frames,)
        Seconds from the first frame (frame rate ``POINT:RATE``).
    xyz : array, shape (n_frames, 3)
        Metres (converted from ``POINT:UNITS``); NaN where the marker was not seen.

    Raises
    ------
    FileNotFoundError, ValueError
        No such file, not a C3D file, or no marker of that name (the message lists them).
    """
    c3d = _require("c3d")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"No such C3D file: {path}")
    with path.open("rb") as handle:
        try:
            reader = c3d.Reader(handle)
        except Exception as exc:  # the library raises plain errors on foreign files
            raise ValueError(f"Cannot read {path}: not a C3D file ({exc})") from exc
        try:
            return _c3d_marker(reader, path, marker)
        except ValueError as exc:
            if str(path) in str(exc):
                raise
            raise ValueError(f"Cannot read {path}: damaged C3D file ({exc})") from exc
        except Exception as exc:  # a damaged file: whatever the library raises, one message
            raise ValueError(
                f"Cannot read {path}: damaged C3D file ({type(exc).__name__}: {exc})"
            ) from exc


def _c3d_marker(reader: Any, path: Path, marker: str) -> tuple[FloatArray, FloatArray]:
    """The body of :func:`read_c3d_marker` on an open reader (any failure: a damaged file)."""
    labels = [str(label).strip() for label in reader.point_labels]
    if marker not in labels:
        raise ValueError(f"No marker {marker!r} in {path}; it has {labels}")
    index = labels.index(marker)
    try:
        units = str(reader.get_string("POINT:UNITS")).strip().lower()
    except Exception:  # no POINT:UNITS parameter: C3D's default is millimetres
        units = "mm"
    if units not in _UNITS:
        raise ValueError(f"Cannot read {path}: unknown POINT:UNITS {units!r}")
    scale = _UNITS[units]
    rate = float(reader.point_rate)
    if not np.isfinite(rate) or rate <= 0:
        raise ValueError(f"Cannot read {path}: POINT:RATE {rate!r} is not a frame rate")
    rows = []
    for _, points, _ in reader.read_frames():
        xyz = np.array(points[index, :3], dtype=np.float64)
        if points[index, 3] < 0:  # the residual is -1 where the marker was not seen
            xyz[:] = np.nan
        rows.append(xyz)
    declared = getattr(reader, "frame_count", None)
    if isinstance(declared, int | np.integer) and len(rows) < declared:
        warnings.warn(
            f"{path} declares {int(declared)} frames but holds {len(rows)} (a truncated "
            "file?); read those",
            UserWarning,
            stacklevel=3,
        )
    if not rows:
        raise ValueError(f"Cannot read {path}: no frames")
    xyz = np.array(rows) * scale
    return np.arange(xyz.shape[0]) / rate, xyz


def _position(message: Any, path: Path, topic: str) -> list[float]:
    """x, y, z of a decoded message: a JSON dict or a ROS 2 message object."""
    if isinstance(message, dict):
        if all(k in message for k in "xyz"):
            return [message["x"], message["y"], message["z"]]
        pos = message.get("position")
        if isinstance(pos, dict) and all(k in pos for k in "xyz"):
            return [pos["x"], pos["y"], pos["z"]]
        if isinstance(pos, list):
            return pos
    else:  # ROS 2: Point, PointStamped (.point), Pose (.position), PoseStamped (.pose.position)
        for path_ in (("point",), ("pose", "position"), ("position",), ()):
            obj = message
            for attr in path_:
                obj = getattr(obj, attr, None)
            if obj is not None and all(hasattr(obj, k) for k in "xyz"):
                return [obj.x, obj.y, obj.z]
    raise ValueError(
        f"Cannot read {path}: messages on {topic!r} need x, y, z, a position or point "
        "(geometry_msgs Point, PointStamped, Pose, PoseStamped, or JSON)"
    )


def _stamp_ns(message: Any, log_time: int) -> int:
    """The message's own ``header.stamp`` in ns (the sensor's clock), else its log time.

    ROS 2 messages carry ``header.stamp.sec`` / ``nanosec``; JSON ones may carry the same
    as ``{"header": {"stamp": {"sec": .., "nanosec": ..}}}``.
    """
    if isinstance(message, dict):
        header = message.get("header")
    else:
        header = getattr(message, "header", None)
    stamp = header.get("stamp") if isinstance(header, dict) else getattr(header, "stamp", None)
    if isinstance(stamp, dict):
        sec, nanosec = stamp.get("sec"), stamp.get("nanosec", 0)
    else:
        sec, nanosec = getattr(stamp, "sec", None), getattr(stamp, "nanosec", 0)
    if isinstance(sec, int) and isinstance(nanosec, int) and (sec or nanosec):
        return sec * 1_000_000_000 + nanosec
    return int(log_time)


def _decoder(channel: Any, schema: Any, path: Path, topic: str) -> Any:
    """A function bytes -> message for the channel's encoding (JSON, or ROS 2 CDR)."""
    if channel.message_encoding == "json":
        return json.loads
    if channel.message_encoding == "cdr":
        _require("mcap_ros2", "formats")
        from mcap_ros2.decoder import DecoderFactory

        decode = DecoderFactory().decoder_for(channel.message_encoding, schema)
        if decode is not None:
            return decode
    raise ValueError(
        f"Cannot read {path}: {topic!r} is {channel.message_encoding!r}-encoded; JSON and "
        "ROS 2 (cdr) messages are read"
    )


def _mcap_messages(handle: Any, path: Path) -> Any:
    """(schema, channel, message) of an MCAP file, recovering one cut off without its summary.

    A file whose writer was killed has no summary (and maybe a torn last record): its
    messages are read linearly up to where it breaks, with a warning. A file that yields no
    message at all is refused with one ``ValueError`` naming it.
    """
    from mcap.reader import NonSeekingReader, make_reader

    got = 0
    try:
        for item in make_reader(handle).iter_messages(log_time_order=False):
            got += 1
            yield item
        return
    except ModuleNotFoundError:
        raise
    except Exception as exc:  # the library's errors on a damaged file, of any type
        if got:
            warnings.warn(
                f"{path} ends early ({type(exc).__name__}); read the {got} messages before it",
                UserWarning,
                stacklevel=3,
            )
            return
        first = exc
    handle.seek(0)
    try:
        for item in NonSeekingReader(handle).iter_messages(log_time_order=False):
            got += 1
            yield item
    except Exception as exc:  # the torn end of a recording whose writer died
        if not got:
            raise ValueError(f"Cannot read {path}: not an MCAP file ({first})") from exc
    warnings.warn(
        f"{path} has no summary (its writer stopped before closing it); recovered {got} messages",
        UserWarning,
        stacklevel=3,
    )


def read_mcap_positions(path: str | os.PathLike[str], topic: str) -> Session:
    """A session from one topic of positions in an MCAP file (JSON or ROS 2 messages).

    ROS 2 bags recorded as MCAP (``ros2 bag record -s mcap``) work directly for
    ``geometry_msgs`` Point, PointStamped, Pose and PoseStamped (needs ``mcap-ros2-support``,
    in the ``formats`` extra). Times are the messages' own ``header.stamp`` where they have
    one (the sensor's clock), else their log times, re-based to the first message (seconds);
    the first message's time is kept as ``metadata["start_time_ns"]``, so beliefs written
    from the session (:func:`write_beliefs_mcap`) line up with the recording. A JSON
    coordinate that is ``null`` is a sample not seen (NaN).
    """
    _require("mcap")

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"No such MCAP file: {path}")
    t, y, topics, decoders = [], [], set(), {}
    with path.open("rb") as handle:
        try:
            for schema, channel, message in _mcap_messages(handle, path):
                topics.add(channel.topic)
                if channel.topic != topic:
                    continue
                if channel.id not in decoders:
                    decoders[channel.id] = _decoder(channel, schema, path, topic)
                where = f"{path}, topic {topic!r}, message {len(t)}"
                try:
                    decoded = decoders[channel.id](message.data)
                except ValueError as exc:
                    raise ValueError(f"Cannot read {where}: not valid JSON ({exc})") from exc
                pos = _position(decoded, path, topic)
                if not isinstance(pos, list | tuple) or len(pos) != 3:
                    raise ValueError(f"Cannot read {where}: expected 3 coordinates, got {pos!r}")
                try:
                    y.append([np.nan if v is None else float(v) for v in pos])
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"Cannot read {where}: a coordinate is not a number") from exc
                t.append(_stamp_ns(decoded, message.log_time))
        except (ValueError, ModuleNotFoundError):
            raise
        except Exception as exc:
            raise ValueError(f"Cannot read {path}: not an MCAP file ({exc})") from exc
    if not t:
        raise ValueError(f"No messages on {topic!r} in {path}; its topics are {sorted(topics)}")
    start = t[0]
    t_arr = np.array([(v - start) * 1e-9 for v in t])  # Python ints: no 64-bit overflow
    meta = {"source": str(path), "topic": topic, "start_time_ns": int(start)}
    try:
        return Session(t_arr, np.array(y, dtype=np.float64), meta)
    except (ValueError, TypeError) as exc:  # e.g. stamps in milliseconds, out of order
        raise ValueError(f"Cannot read {path}, topic {topic!r}: {exc}") from exc


def belief_schema(names: list[str]) -> dict[str, Any]:
    """JSON schema of a :func:`belief_message` over the tasks ``names``."""
    per_task = {
        "type": "object",
        "properties": {
            k: {"type": "number"}
            for k in ("probability", "phase", "phase_std", "alpha", "alpha_std")
        },
    }
    return {
        "type": "object",
        "title": "phasefilter.Belief",
        "properties": {
            "t": {"type": "number", "description": "seconds since onset"},
            "task": {"type": "string", "enum": names},
            "tasks": {"type": "object", "properties": {n: per_task for n in names}},
        },
    }


def belief_message(
    names: Any,
    t: float,
    probability: Any,
    phase: Any,
    phase_std: Any,
    alpha: Any,
    alpha_std: Any,
) -> dict[str, Any]:
    """One belief as a JSON-ready dict.

    ``t``, the most probable ``task``, and per task its probability, phase, phase std, alpha
    and alpha std (each argument an array of shape (n_tasks,)).
    """
    names = list(names)
    best = names[int(np.argmax(probability))]
    tasks = {
        name: {
            "probability": float(probability[k]),
            "phase": float(phase[k]),
            "phase_std": float(phase_std[k]),
            "alpha": float(alpha[k]),
            "alpha_std": float(alpha_std[k]),
        }
        for k, name in enumerate(names)
    }
    return {"t": float(t), "task": best, "tasks": tasks}


ROBOT_SCHEMA = {
    "type": "object",
    "title": "phasefilter.RobotPrediction",
    "properties": {
        "t": {"type": "number", "description": "seconds since onset"},
        "task": {"type": "string"},
        "joints": {"type": "array", "items": {"type": "number"}},
    },
}


def write_beliefs_mcap(
    path: str | os.PathLike[str],
    history: Any,
    robot: FloatArray | None = None,
    start_time_ns: int | None = None,
) -> Path:
    """Write an online-filter run as MCAP (atomically); returns the path.

    Parameters
    ----------
    path : path-like
    history : FilterHistory
        ``OnlineFilter(..., record=True).history()``.
    robot : array, shape (n_samples, n_robot), optional
        The robot joints the filter predicts at each sample's time (e.g.
        ``online.predict_robot_mean([t])`` after each update), on ``/phasefilter/robot``.
    start_time_ns : int, optional
        The source recording's clock at ``t = 0`` (ns; a session read by
        :func:`read_mcap_positions` has it as ``metadata["start_time_ns"]``): message times
        are ``start_time_ns + t``, so the beliefs line up with the recording. Default 0.
    """
    _require("mcap")
    from mcap.writer import Writer

    names = list(history.names)
    n = history.t.size
    start = 0 if start_time_ns is None else int(start_time_ns)
    if start < 0:
        raise ValueError(f"Expected start_time_ns >= 0, got {start}")
    if robot is not None:
        robot = np.asarray(robot, dtype=np.float64)
        if robot.ndim != 2 or robot.shape[0] != n:
            raise ValueError(f"Expected robot with shape ({n}, n_robot), got {robot.shape}")

    def write(handle: Any) -> None:
        writer = Writer(handle)
        writer.start(profile="", library="phasefilter")
        schema_id = writer.register_schema(
            "phasefilter.Belief", "jsonschema", json.dumps(belief_schema(names)).encode()
        )
        belief_channel = writer.register_channel(BELIEF_TOPIC, "json", schema_id)
        if robot is not None:
            robot_schema = writer.register_schema(
                "phasefilter.RobotPrediction", "jsonschema", json.dumps(ROBOT_SCHEMA).encode()
            )
            robot_channel = writer.register_channel(ROBOT_TOPIC, "json", robot_schema)
        for j in range(n):
            stamp = start + int(round(float(history.t[j]) * 1e9))
            body = belief_message(
                names,
                history.t[j],
                history.probabilities[j],
                history.phase[j],
                history.phase_std[j],
                history.alpha[j],
                history.alpha_std[j],
            )
            best = body["task"]
            writer.add_message(belief_channel, stamp, json.dumps(body).encode(), stamp, j)
            if robot is not None:
                joints = {"t": float(history.t[j]), "task": best, "joints": robot[j].tolist()}
                writer.add_message(robot_channel, stamp, json.dumps(joints).encode(), stamp, j)
        writer.finish()

    return archive.atomic_write(path, write)


def read_beliefs_mcap(path: str | os.PathLike[str]) -> dict[str, list[dict[str, Any]]]:
    """The messages of :func:`write_beliefs_mcap` by topic, decoded (JSON)."""
    _require("mcap")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"No such MCAP file: {path}")
    out: dict[str, list[dict[str, Any]]] = {}
    with path.open("rb") as handle:
        try:
            for _, channel, message in _mcap_messages(handle, path):
                out.setdefault(channel.topic, []).append(json.loads(message.data))
        except ValueError as exc:
            if str(path) in str(exc):
                raise
            raise ValueError(f"Cannot read {path}: a message is not JSON ({exc})") from exc
    return out
