"""A recorded session: the human samples a robot received, optionally its own joints.

Two file forms, both written atomically (:func:`phasefilter.archive.atomic_write`):

- ``.npz`` (:meth:`Session.save` / :meth:`Session.load`): the versioned phasefilter archive
  (arrays ``t``, ``y`` and, when recorded, ``robot``; the metadata in the JSON header).
  Version 1 files (no robot) still load.
- ``.csv`` (:meth:`Session.to_csv` / :meth:`Session.from_csv`): one row per sample. The
  first line is a comment ``# phasefilter session {json metadata}``; the header names the
  columns: ``t`` (seconds since onset), then ``human_0 .. human_{P-1}`` and optionally
  ``robot_0 .. robot_{Q-1}`` (the robot's recorded joints, radians). An empty cell (or
  ``nan``) is a sample not seen. Columns may come in any order; extra columns are refused.
"""

from __future__ import annotations

import csv
import io as _stdio
import json
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phasefilter._core.types import FloatArray
from phasefilter._core.validation import check_float_array, check_scalar

SESSION_KIND = "Session"
SESSION_VERSION = 2
CSV_MAGIC = "# phasefilter session"
_COLUMN = re.compile(r"^(human|robot)_(\d+)$")


@dataclass(frozen=True, slots=True)
class Session:
    """A recorded stream of human observations, as an online filter received it.

    Parameters
    ----------
    t : array_like, shape (n_samples,)
        Seconds since the onset of the human movement, non-decreasing, finite.
    y : array_like, shape (n_samples, n_human)
        Observed human DoFs; NaN marks what was not seen (occlusion, dropout).
    metadata : dict, optional
        JSON-serialisable notes (sensor, subject, task label ...), kept in saved files.
    robot : array_like, shape (n_samples, n_robot), optional
        The robot's joints recorded at the same times (radians), for comparing a smoothed
        or predicted robot trajectory with what was executed; NaN where not recorded.
    """

    t: FloatArray
    y: FloatArray
    metadata: dict = field(default_factory=dict, compare=False)
    robot: FloatArray | None = None

    def __post_init__(self) -> None:
        t = check_float_array(self.t, "t", ndim=1)
        if (np.diff(t) <= 0).any():
            j = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            raise ValueError(
                f"Expected t strictly increasing (one sample per time, in arrival order), got "
                f"t[{j}] = {t[j]:.9g} after t[{j - 1}] = {t[j - 1]:.9g}"
            )
        y = check_float_array(self.y, "y", ndim=2, allow_nan=True)
        if y.shape[0] != t.shape[0]:
            raise ValueError(f"Expected y with shape ({t.shape[0]}, n_human), got {y.shape}")
        arrays = {"t": t, "y": y}
        if self.robot is not None:
            robot = check_float_array(self.robot, "robot", ndim=2, allow_nan=True)
            if robot.shape[0] != t.shape[0]:
                raise ValueError(
                    f"Expected robot with shape ({t.shape[0]}, n_robot), got {robot.shape}"
                )
            arrays["robot"] = robot
        for name, arr in arrays.items():
            arr = np.array(arr, dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not isinstance(self.metadata, dict):
            raise TypeError(f"Expected metadata as a dict, got {type(self.metadata).__name__}")
        try:
            json.dumps(self.metadata)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"Expected JSON-serialisable metadata ({exc})") from exc
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def n_human(self) -> int:
        """Number of observed DoFs P."""
        return int(self.y.shape[1])

    @property
    def n_robot(self) -> int:
        """Number of recorded robot joints Q (0 when none were recorded)."""
        return 0 if self.robot is None else int(self.robot.shape[1])

    @property
    def duration(self) -> float:
        """Time of the last sample (s); 0 for an empty session."""
        return float(self.t[-1]) if self.n_samples else 0.0

    def __repr__(self) -> str:
        seen = float(np.mean(~np.isnan(self.y))) if self.y.size else 0.0
        robot = f", n_robot={self.n_robot}" if self.robot is not None else ""
        return (
            f"Session(n_samples={self.n_samples}, n_human={self.n_human}{robot}, "
            f"duration={self.duration:.3g} s, seen={100 * seen:.0f} %)"
        )

    # ---------------------------------------------------------------- npz files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a versioned ``.npz`` (arrays + JSON header), atomically; returns the path."""
        from phasefilter._core import archive

        arrays = {"t": self.t, "y": self.y}
        if self.robot is not None:
            arrays["robot"] = self.robot
        return archive.save_archive(
            path, SESSION_KIND, SESSION_VERSION, arrays, {"metadata": self.metadata}
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, verify: bool = True) -> Session:
        """Read a file written by :meth:`save` (versions 1 and 2) or a :class:`SessionRecorder`.

        A recorder's file (CSV, first line ``# phasefilter session``) may end in a sample cut
        off by a crash; that sample is dropped. ``ValueError`` on a bad file. ``verify=False``
        loads an ``.npz`` without checksums (with a warning).
        """
        from phasefilter._core import archive

        path = Path(path)
        if path.is_dir():
            raise ValueError(f"Expected a session file, got the directory {path}")
        if path.exists():
            with open(path, "rb") as handle:
                start = handle.read(len(CSV_MAGIC) + 3).removeprefix(b"\xef\xbb\xbf")
            if start.startswith(CSV_MAGIC.encode()):
                return cls.from_csv(path)
        arrays, header = archive.load_archive(
            path, SESSION_KIND, (1, SESSION_VERSION), verify=verify
        )
        archive.require_arrays(arrays, ("t", "y"), path)
        try:
            return cls(arrays["t"], arrays["y"], header.get("metadata", {}), arrays.get("robot"))
        except Exception as exc:  # arrays that parse but do not make a session
            raise ValueError(f"Cannot read {path}: not a valid session ({exc})") from exc

    # ---------------------------------------------------------------- csv files
    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the session as CSV (format in the module docstring), atomically."""
        from phasefilter._core import archive

        header = ["t"] + [f"human_{i}" for i in range(self.n_human)]
        header += [f"robot_{j}" for j in range(self.n_robot)]
        columns = [self.t[:, None], self.y] + ([self.robot] if self.robot is not None else [])
        table = np.hstack(columns)
        text = _stdio.StringIO()
        text.write(f"{CSV_MAGIC} {json.dumps(self.metadata)}\n")
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(header)
        for row in table:
            writer.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
        data = text.getvalue().encode("utf-8")
        return archive.atomic_write(path, lambda handle: handle.write(data))

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> Session:
        """Read a CSV session (format in the module docstring).

        A phasefilter session file (first line ``# phasefilter session``) always ends its
        rows with a line end, so a last line without one is a sample cut off mid-write (a
        :class:`SessionRecorder` whose process died): it is dropped, with a warning. A file
        saved by a spreadsheet as "CSV UTF-8" (with a byte-order mark) reads as well.

        Raises
        ------
        FileNotFoundError
            If ``path`` does not exist.
        ValueError
            Naming the line and column: no ``t`` or no ``human_*`` column, an unknown or
            repeated column, a gap in the numbering, a row with the wrong number of fields,
            a cell that is not a number, or times that do not increase.
        """
        path = Path(path)
        if path.is_dir():
            raise ValueError(f"Expected a session file, got the directory {path}")
        if not path.exists():
            raise FileNotFoundError(f"No such session file: {path}")
        try:
            with open(path, encoding="utf-8-sig", newline="") as handle:
                text = handle.read()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a text (UTF-8) CSV file ({exc.reason})") from exc
        lines = text.splitlines()
        ours = bool(lines) and lines[0].startswith(CSV_MAGIC)
        if ours and not text.endswith(("\n", "\r")) and _torn(lines):
            warnings.warn(
                f"{path}: the last line is incomplete (a sample cut off mid-write); dropped",
                UserWarning,
                stacklevel=2,
            )
            lines = lines[:-1]
        metadata: dict[str, Any] = {}
        rows = []
        header: list[str] | None = None
        for number, line in enumerate(lines, start=1):
            if line.startswith("#"):
                if line.startswith(CSV_MAGIC) and header is None:
                    try:
                        metadata = json.loads(line[len(CSV_MAGIC) :].strip() or "{}")
                    except json.JSONDecodeError as exc:
                        raise ValueError(f"{path}:{number}: corrupt metadata comment") from exc
                continue
            if not line.strip():
                continue
            try:
                fields = next(csv.reader([line]))
            except csv.Error as exc:
                raise ValueError(f"{path}:{number}: not a CSV row ({exc})") from exc
            if header is None:
                header = [name.strip() for name in fields]
                continue
            if len(fields) != len(header):
                raise ValueError(
                    f"{path}:{number}: expected {len(header)} fields ({', '.join(header)}), "
                    f"got {len(fields)}"
                )
            rows.append((number, fields))
        if header is None:
            raise ValueError(f"{path}: no header line (expected columns t, human_0, ...)")
        order = column_order(header, path)
        table = np.empty((len(rows), len(header)))
        for i, (number, fields) in enumerate(rows):
            for j, cell in enumerate(fields):
                cell = cell.strip()
                try:
                    table[i, j] = float(cell) if cell else np.nan
                except ValueError as exc:
                    raise ValueError(
                        f"{path}:{number}: column {header[j]!r}: expected a number, got {cell!r}"
                    ) from exc
        t = table[:, order["t"][0]]
        if not np.isfinite(t).all():
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            number, cell = rows[i][0], rows[i][1][order["t"][0]].strip()
            what = "must not be empty" if not cell else f"must be a finite number, got {cell!r}"
            raise ValueError(f"{path}:{number}: column 't' {what}")
        steps = np.flatnonzero(np.diff(t) <= 0)
        if steps.size:
            i = int(steps[0]) + 1
            raise ValueError(
                f"{path}:{rows[i][0]}: t = {t[i]:.9g} does not come after the previous line's "
                f"{t[i - 1]:.9g} (times must increase: one sample per time)"
            )
        y = table[:, order["human"]]
        robot = table[:, order["robot"]] if order["robot"] else None
        try:
            return cls(t, y, metadata if isinstance(metadata, dict) else {}, robot)
        except (ValueError, TypeError) as exc:  # e.g. a cell of 1e999: name the file
            raise ValueError(f"{path}: {exc}") from exc


def _torn(lines: list[str]) -> bool:
    """Whether the last line of a recorder's file (no line end after it) was cut off.

    A row with all its fields, each empty or a number, is complete: the recorder writes each
    row in one piece, and an editor may drop the final line end. Fewer fields, or a field
    that is no number, is a row cut off mid-write.
    """
    header = next((line for line in lines if line and not line.startswith("#")), None)
    last = lines[-1]
    if header is None or last is header:
        return False
    try:
        fields = next(csv.reader([last]))
        width = len(next(csv.reader([header])))
    except (csv.Error, StopIteration):
        return True
    if len(fields) != width:
        return True
    try:
        for cell in fields:
            if cell.strip():
                float(cell)
    except ValueError:
        return True
    return False


def column_order(header: list[str], path: Path) -> dict[str, list[int]]:
    """Column indices of ``t``, ``human_0..`` and ``robot_0..`` in numbering order."""
    found: dict[str, dict[int, int]] = {"human": {}, "robot": {}}
    t_index = []
    for j, name in enumerate(header):
        if name == "t":
            t_index.append(j)
            continue
        match = _COLUMN.match(name)
        if match is None:
            raise ValueError(f"{path}: unknown column {name!r} (expected t, human_<i>, robot_<j>)")
        group, number = match.group(1), int(match.group(2))
        if number in found[group]:
            raise ValueError(f"{path}: column {name!r} appears twice")
        found[group][number] = j
    if len(t_index) != 1:
        raise ValueError(f"{path}: expected exactly one column 't', got {len(t_index)}")
    if not found["human"]:
        raise ValueError(f"{path}: missing columns human_0, human_1, ... (the observed DoFs)")
    order: dict[str, list[int]] = {"t": t_index}
    for group, columns in found.items():
        missing = sorted(set(range(len(columns))) - set(columns))
        if missing:
            raise ValueError(f"{path}: missing column {group}_{missing[0]}")
        order[group] = [columns[i] for i in range(len(columns))]
    return order


class SessionRecorder:
    """Append-only, crash-safe recording of a live stream, one CSV row per sample.

    The file is a session CSV (module docstring) written as samples arrive: the metadata
    comment and the header first, then each sample's row, handed to the operating system in
    one unbuffered write before :meth:`append` returns. A process killed at any moment (even
    with SIGKILL) leaves a file that :meth:`Session.load` reads, missing at most the sample
    being written. ``fsync=True`` also forces every row to disk (survives a power cut;
    slower).

    A write that fails (``OSError``: a full disk, a lost mount) leaves the file exactly as
    it was before that :meth:`append` (the partial row is cut off again), so a caller may
    retry the same sample without duplicating it; if even that repair fails, the recorder
    refuses every later append.

    Parameters
    ----------
    path : path-like
        The file to create (``.csv`` recommended); an existing file is refused.
    n_human : int
        Human DoFs per sample.
    metadata : dict, optional
        JSON-serialisable, on the first line.
    n_robot : int
        Robot DoFs recorded with each sample (0: none).
    fsync : bool
        Force every row to disk as well (survives a power cut; slower).

    Notes
    -----
    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_human: int,
        metadata: dict | None = None,
        *,
        n_robot: int = 0,
        fsync: bool = False,
    ) -> None:
        from phasefilter._core.validation import check_int

        self.path = Path(path)
        self.n_human = check_int(n_human, "n_human", minimum=1)
        self.n_robot = check_int(n_robot, "n_robot", minimum=0)
        self.fsync = bool(fsync)
        self.metadata = dict(metadata or {})
        self.n_samples = 0
        self._last_t = -np.inf
        self._broken: str | None = None
        header = ["t"] + [f"human_{i}" for i in range(self.n_human)]
        header += [f"robot_{j}" for j in range(self.n_robot)]
        try:
            meta = json.dumps(metadata or {})
        except TypeError as exc:
            raise TypeError(f"Expected metadata JSON-serialisable, got {metadata!r}") from exc
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
        self._fd: int | None = os.open(self.path, flags, 0o666)
        self._size = 0
        self._write(f"{CSV_MAGIC} {meta}\n{','.join(header)}\n".encode())

    def _write(self, data: bytes) -> None:
        """Write ``data`` at the end, or restore the file and raise the ``OSError``."""
        try:
            done = 0
            while done < len(data):
                done += os.write(self._fd, data[done:])
            if self.fsync:
                os.fsync(self._fd)
        except OSError:
            try:
                os.ftruncate(self._fd, self._size)
                os.lseek(self._fd, self._size, os.SEEK_SET)
            except OSError as repair:
                self._broken = f"a failed write could not be undone ({repair})"
            raise
        self._size += len(data)

    def append(self, t: float, y: Any, robot: Any = None) -> None:
        """Record one sample: time (s, after the previous one), human DoFs (NaN = unseen).

        Raises
        ------
        ValueError, TypeError
            On a bad sample (nothing is written), or a closed or broken recorder.
        OSError
            When the write fails; the file is then as it was before the call.
        """
        if self._fd is None:
            raise ValueError(f"The recorder of {self.path} is closed")
        if self._broken:
            raise ValueError(f"The recorder of {self.path} is unusable: {self._broken}")
        t = check_scalar(t, "t")
        if t <= self._last_t:
            raise ValueError(
                f"Expected t finite and after the previous sample's {self._last_t}, got {t}"
            )
        y = check_float_array(y, "y", ndim=1, allow_nan=True)
        if y.shape != (self.n_human,):
            raise ValueError(f"Expected y with shape ({self.n_human},), got {y.shape}")
        cells = [repr(t)] + ["" if np.isnan(v) else repr(float(v)) for v in y]
        if self.n_robot:
            r = (
                np.full(self.n_robot, np.nan)
                if robot is None
                else check_float_array(robot, "robot", ndim=1, allow_nan=True)
            )
            if r.shape != (self.n_robot,):
                raise ValueError(f"Expected robot with shape ({self.n_robot},), got {r.shape}")
            cells += ["" if np.isnan(v) else repr(float(v)) for v in r]
        self._write((",".join(cells) + "\n").encode())
        self._last_t = t
        self.n_samples += 1

    def next_segment(self) -> SessionRecorder:
        """Close this file and start the next segment of the recording (a new trial).

        ``run.csv`` is followed by ``run-2.csv``, ``run-3.csv``, ...: the same columns and
        metadata, plus ``"segment"`` (its number) and ``"follows"`` (the previous file's
        name). Its times start afresh.
        """
        self.close()
        number = int(self.metadata.get("segment", 1)) + 1
        stem = self.path.stem.rsplit("-", 1)[0] if self.metadata.get("segment") else self.path.stem
        path = self.path.with_name(f"{stem}-{number}{self.path.suffix}")
        meta = {**self.metadata, "segment": number, "follows": self.path.name}
        return type(self)(path, self.n_human, meta, n_robot=self.n_robot, fsync=self.fsync)

    @property
    def last_t(self) -> float:
        """Time of the latest recorded sample (-inf before the first)."""
        return float(self._last_t)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._fd is None

    def close(self) -> None:
        """Force the file to disk and close it (idempotent)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)

    def __repr__(self) -> str:
        state = "closed" if self.closed else ("broken" if self._broken else "open")
        return f"SessionRecorder({str(self.path)!r}, n_samples={self.n_samples}, {state})"
