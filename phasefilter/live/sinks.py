"""Where the live service's outputs go: a :class:`Sink` protocol and the sinks we ship.

- :class:`LslSink`: two LSL outlets, ``<prefix>-belief`` (type ``phasefilter.belief``;
  channels :func:`~phasefilter.live.messages.belief_channels`) and ``<prefix>-robot`` (type
  ``phasefilter.robot``; the predicted robot joints over the horizon, step-major, the next
  command first), each sample stamped with its input sample's stamp;
- :class:`FoxgloveSink`: the same as JSON messages with JSON schemas on a Foxglove WebSocket
  server (``foxglove-sdk``), topics ``/phasefilter/belief`` and ``/phasefilter/robot``;
- :class:`McapSink`: those messages into an MCAP file as they come (``mcap``);
- :class:`RecorderSink`: every sample of every trial, crash-safe, one session CSV a trial
  (:class:`phasefilter.SessionRecorder`), with the robot's next command beside it, and a
  JSON summary per finished trial (its onset, counts and lag);
- :class:`CollectSink`: the outputs in a list (the Python API's and the tests' sink).

A sink of your own (a robot driver, a ZeroMQ socket) needs ``open``, ``write`` and
``close``; ``write`` runs in the service loop, so it must be quick.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from phasefilter._core import archive
from phasefilter.io.formats import BELIEF_TOPIC, ROBOT_TOPIC
from phasefilter.io.session import SessionRecorder
from phasefilter.live.messages import (
    Header,
    Output,
    belief_body,
    belief_channels,
    belief_row,
    json_safe,
    live_belief_schema,
    live_robot_schema,
    robot_body,
    robot_channels,
)

#: Stream name prefix of the LSL outlets (``phasefilter-belief``, ``phasefilter-robot``).
DEFAULT_PREFIX = "phasefilter"


@runtime_checkable
class Sink(Protocol):
    """What the service writes each output to, in input order."""

    def open(self, header: Header) -> None:
        """Get ready (create outlets, files); called once before the first output."""

    def write(self, out: Output) -> None:
        """Take one output."""

    def close(self) -> None:
        """Flush and release everything (idempotent); called however the service ends."""


class CollectSink:
    """Keeps every output in :attr:`outputs` (and the header in :attr:`header`)."""

    def __init__(self) -> None:
        self.header: Header | None = None
        self.outputs: list[Output] = []

    def open(self, header: Header) -> None:
        """Remember the header."""
        self.header = header

    def write(self, out: Output) -> None:
        """Append the output."""
        self.outputs.append(out)

    def close(self) -> None:
        """Nothing to release."""


def wall_offset_ns() -> int:
    """Nanoseconds to add to a service-clock (LSL ``local_clock``) time for wall-clock time."""
    from phasefilter.live.sources import _lsl

    return time.time_ns() - int(round(_lsl().local_clock() * 1e9))


class LslSink:
    """Belief and robot command as two LSL outlets.

    Parameters
    ----------
    prefix : str
        Stream names are ``<prefix>-belief`` and ``<prefix>-robot``.
    """

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        self.prefix = str(prefix)
        self.belief_name = f"{self.prefix}-belief"
        self.robot_name = f"{self.prefix}-robot"
        self._belief: Any = None
        self._robot: Any = None

    @staticmethod
    def _outlet(name: str, kind: str, labels: list[str], source_id: str) -> Any:
        from phasefilter.live.sources import _lsl

        pylsl = _lsl()
        info = pylsl.StreamInfo(
            name, kind, len(labels), pylsl.IRREGULAR_RATE, pylsl.cf_double64, source_id
        )
        channels = info.desc().append_child("channels")
        for label in labels:
            channels.append_child("channel").append_child_value("label", label)
        return pylsl.StreamOutlet(info)

    def open(self, header: Header) -> None:
        """Create the two outlets (channel labels in their descriptions)."""
        self._belief = self._outlet(
            self.belief_name,
            "phasefilter.belief",
            belief_channels(header.names),
            f"{self.belief_name}-{os.getpid()}",
        )
        self._robot = self._outlet(
            self.robot_name,
            "phasefilter.robot",
            robot_channels(header.horizon.size, header.n_robot),
            f"{self.robot_name}-{os.getpid()}",
        )

    def write(self, out: Output) -> None:
        """Push the belief and the robot command, stamped with the input's stamp."""
        self._belief.push_sample(belief_row(out).tolist(), out.transport_stamp)
        self._robot.push_sample(out.robot.ravel().tolist(), out.transport_stamp)

    def close(self) -> None:
        """Drop the outlets (their streams disappear)."""
        self._belief = self._robot = None


class FoxgloveSink:
    """Belief and robot command on a Foxglove WebSocket server (JSON, with schemas).

    Parameters
    ----------
    port : int
        TCP port (0: any free one; :attr:`port` tells which after :meth:`open`).
    host : str
    """

    def __init__(self, port: int = 8765, host: str = "127.0.0.1") -> None:
        self.host, self.requested_port = host, int(port)
        self.port: int | None = None
        self._server: Any = None
        self._channels: tuple[Any, Any] | None = None
        self._horizon: np.ndarray | None = None
        self._offset_ns = 0

    def open(self, header: Header) -> None:
        """Start the server and advertise the two channels."""
        try:
            import foxglove
        except ModuleNotFoundError as exc:
            raise ModuleNotFoundError(
                "foxglove-sdk is needed for --foxglove; install it with pip install "
                '"phasefilter[live]"',
                name="foxglove",
            ) from exc
        context = self._context = foxglove.Context()  # kept: channels die with it
        try:
            self._server = foxglove.start_server(
                name="phasefilter", host=self.host, port=self.requested_port, context=context
            )
        except RuntimeError as exc:  # the SDK's error for a port in use or not allowed
            raise OSError(
                f"cannot start the Foxglove server on {self.host}:{self.requested_port} (in use? "
                f"pass another port to --foxglove): {str(exc).splitlines()[0]}"
            ) from exc
        self._channels = (
            foxglove.Channel(
                BELIEF_TOPIC, schema=live_belief_schema(header.names), context=context
            ),
            foxglove.Channel(ROBOT_TOPIC, schema=live_robot_schema(), context=context),
        )
        self._horizon = header.horizon
        self._offset_ns = wall_offset_ns()
        self.port = self._server.port  # set last: a client that waits for it sees the channels

    def write(self, out: Output) -> None:
        """Log the two messages at the input sample's wall-clock time."""
        belief, robot = self._channels
        stamp = _nanoseconds(self._offset_ns, out.transport_stamp)
        belief.log(json_safe(belief_body(out)), log_time=stamp)
        robot.log(json_safe(robot_body(out, self._horizon)), log_time=stamp)

    def close(self) -> None:
        """Stop the server."""
        if self._server is not None:
            server, self._server = self._server, None
            server.stop()


#: Seconds between flushes of the live MCAP file: what a killed service can lose at most.
MCAP_FLUSH_S = 0.5
#: Chunk size of the live MCAP file (bytes); a chunk also ends at every flush.
MCAP_CHUNK_BYTES = 64 * 1024


class McapSink:
    """Belief and robot command messages into an MCAP file, written as they come.

    Parameters
    ----------
    path : path-like
        The file to create; an existing file is refused (nothing is overwritten). A
        process killed before :meth:`close` leaves the messages written up to
        :data:`MCAP_FLUSH_S` seconds before it (small chunks, flushed to the file on that
        timer), without the file's summary;
        :func:`phasefilter.io.formats.read_beliefs_mcap` recovers them.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; choose another MCAP file")
        self._handle: Any = None
        self._writer: Any = None
        self._sequence = 0

    def open(self, header: Header) -> None:
        """Create the file and register the schemas and channels."""
        from phasefilter.io.formats import _require

        _require("mcap")
        from mcap.writer import Writer

        self._handle = self.path.open("xb")
        self._writer = Writer(self._handle, chunk_size=MCAP_CHUNK_BYTES)
        self._writer.start(profile="", library="phasefilter")
        ids = []
        for topic, title, schema in (
            (BELIEF_TOPIC, "phasefilter.Belief", live_belief_schema(header.names)),
            (ROBOT_TOPIC, "phasefilter.RobotCommand", live_robot_schema()),
        ):
            sid = self._writer.register_schema(title, "jsonschema", json.dumps(schema).encode())
            ids.append(self._writer.register_channel(topic, "json", sid))
        self._ids = tuple(ids)
        self._horizon = header.horizon
        self._offset_ns = wall_offset_ns()
        self._writer.flush()  # the file is readable from the start
        self._flushed = time.monotonic()

    def write(self, out: Output) -> None:
        """Append the two messages (log time: the input sample's wall-clock time)."""
        stamp = _nanoseconds(self._offset_ns, out.transport_stamp)
        for channel, body in zip(
            self._ids, (belief_body(out), robot_body(out, self._horizon)), strict=True
        ):
            data = json.dumps(json_safe(body)).encode()
            self._writer.add_message(channel, stamp, data, stamp, self._sequence)
        self._sequence += 1
        if time.monotonic() - self._flushed >= MCAP_FLUSH_S:
            self._writer.flush()  # ends the chunk, writes it and flushes the file
            self._flushed = time.monotonic()

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._handle is not None:
            handle, self._handle = self._handle, None
            try:
                self._writer.finish()
            finally:
                handle.close()


def _nanoseconds(offset_ns: int, stamp: float) -> int:
    """A message time in ns (``offset_ns + stamp``), clipped to MCAP's unsigned 64 bits."""
    value = offset_ns + round(stamp * 1e9)
    return min(max(value, 0), 2**64 - 1)


class RecorderSink:
    """Every sample of every trial, crash-safe, into a folder.

    ``<folder>/trial-001.csv`` (then ``-002`` ...) is a session CSV of the trial's raw samples,
    time in seconds since the trial's first sample (the person at rest included), with the
    robot's next command (``robot_*`` columns); its first line's metadata says which stamp
    ``t = 0`` is. When a trial ends, ``trial-001.json`` holds its summary: the detected onset
    in the CSV's time (``onset_t``; pass ``t - onset_t`` to the filter), sample, rejection and
    reconnect counts, the largest lag; it is written when the trial starts and again when it
    ends, so a killed service leaves it too.

    A sample the session CSV cannot hold as it arrived (a stamp that is not a number or does
    not come after the previous row's, an infinite value) is never altered to fit: it goes,
    with its stamp, values and the reason, as one row of ``trial-001-rejected.csv``
    (columns ``stamp,reason,human_0,..``), and the trial's summary counts it.

    Parameters
    ----------
    folder : path-like
        Created if missing; a folder that already holds trial files is refused.
    fsync : bool
        Force each row to disk (:class:`phasefilter.SessionRecorder`).
    """

    def __init__(self, folder: str | os.PathLike[str], *, fsync: bool = False) -> None:
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise NotADirectoryError(f"{self.folder} is a file; --record takes a folder")
        if self.folder.is_dir() and any(self.folder.glob("trial-*")):
            raise FileExistsError(
                f"{self.folder} already holds a recording (trial-* files); choose another folder"
            )
        self.fsync = bool(fsync)
        self.paths: list[Path] = []
        self._recorder: SessionRecorder | None = None
        self._trial = 0
        self._summary: dict[str, Any] = {}

    def open(self, header: Header) -> None:
        """Create the folder."""
        self.folder.mkdir(parents=True, exist_ok=True)
        self._header = header

    def _start_trial(self, out: Output) -> None:
        self._finish_trial()
        self._trial = out.trial
        path = self.folder / f"trial-{out.trial:03d}.csv"
        meta = {
            "source": self._header.source,
            "method": self._header.method,
            "trial": out.trial,
            "stamp_at_t0": out.stamp,
            "clock": "seconds since the trial's first sample; onset_t in the .json summary",
            "robot": "the next robot command the service sent after each sample",
        }
        self._recorder = SessionRecorder(
            path, self._header.n_human, meta, n_robot=self._header.n_robot, fsync=self.fsync
        )
        self.paths.append(path)
        self._t0 = out.stamp if np.isfinite(out.stamp) else None
        self._rejected_log = None
        self._summary = {
            "trial": out.trial,
            "csv": path.name,
            "stamp_at_t0": out.stamp,
            "onset_t": None,
            "n_samples": 0,
            "n_rejected": 0,
            "max_lag_s": 0.0,
            "n_unrecordable": 0,
        }
        self._write_summary(path)

    def _write_summary(self, csv_path: Path) -> None:
        summary = json.dumps(self._summary, indent=1).encode()
        target = csv_path.with_suffix(".json")
        archive.atomic_write(target, lambda handle: handle.write(summary))

    def _finish_trial(self) -> None:
        if self._recorder is None:
            return
        recorder, self._recorder = self._recorder, None
        recorder.close()
        if self._rejected_log is not None:
            self._rejected_log.close()
            self._rejected_log = None
        self._write_summary(recorder.path)

    def _log_unrecordable(self, out: Output, why: str) -> None:
        """One row of the trial's rejected-samples file: the sample exactly as it arrived."""
        if self._rejected_log is None:
            path = self._recorder.path.with_name(self._recorder.path.stem + "-rejected.csv")
            self._rejected_log = open(path, "x", buffering=1, encoding="utf-8")  # noqa: SIM115
            columns = ",".join(f"human_{i}" for i in range(self._header.n_human))
            self._rejected_log.write(f"stamp,reason,{columns}\n")
            self.paths.append(path)
        reason = (out.reason or why).replace('"', "'").replace("\n", " ")
        values = ",".join(repr(float(v)) for v in np.asarray(out.y, dtype=float).ravel())
        self._rejected_log.write(f'{float(out.stamp)!r},"{reason}",{values}\n')
        self._summary["n_unrecordable"] += 1

    def write(self, out: Output) -> None:
        """Append the sample (a new trial opens a new file); never changes a time."""
        if self._recorder is None or out.trial != self._trial:
            self._start_trial(out)
        if self._t0 is None and np.isfinite(out.stamp):
            self._t0 = out.stamp
            self._summary["stamp_at_t0"] = out.stamp
        y = np.asarray(out.y, dtype=float)
        t = out.stamp - self._t0 if self._t0 is not None else float("nan")
        if not np.isfinite(t):
            self._log_unrecordable(out, "stamp is not a number")
        elif t <= self._recorder.last_t:
            self._log_unrecordable(out, "stamp does not come after the previous row's")
        elif np.isinf(y).any():
            self._log_unrecordable(out, "a value is infinite")
        else:
            self._recorder.append(t, y, out.robot[0])
        summary = self._summary
        summary["n_samples"] += 1
        summary["n_rejected"] += out.status == "rejected"
        if np.isfinite(out.lag):
            summary["max_lag_s"] = max(summary["max_lag_s"], out.lag)
        if summary["onset_t"] is None and out.status == "filtered" and np.isfinite(t):
            summary["onset_t"] = t - out.t
            self._write_summary(self._recorder.path)  # the onset survives a kill too

    def close(self) -> None:
        """Close the open trial's file and write its summary (idempotent)."""
        self._finish_trial()
