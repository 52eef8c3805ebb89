"""Demonstrations in and out as one CSV table: your own recordings into a task library.

Layout (one row per sample; the header names the columns; ``#`` lines are comments)::

    task,demo,t,human_0,human_1,human_2,robot_0,...,robot_6
    plate_handover,0,0.00,0.41,0.02,0.13,0.10,...
    plate_handover,0,0.02,0.41,0.02,0.14,0.10,...
    ...
    screw_handover,7,0.00,...

- ``task``: the task's name; ``demo``: any label of the trial within its task (rows of one
  trial together, in time order);
- ``t``: seconds; a trial's first row is its onset (times are re-based to start at 0, so
  start each trial at the onset of the human movement, or trim it with
  :func:`phasefilter.trim_to_onset`);
- ``human_*``: the observed human DoFs (e.g. a wrist's XYZ in metres), at least one;
  ``robot_*``: the robot DoFs (e.g. joint angles in radians), possibly none. Every cell of a
  demonstration must be a finite number.
"""

from __future__ import annotations

import csv
import io as stdio
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from phasefilter._core import archive
from phasefilter.io.session import column_order
from phasefilter.model.demonstration import Demonstration

KEY_COLUMNS = ("task", "demo", "t")


def _split_header(header: list[str], path: Path) -> tuple[list[int], list[int]]:
    """Indices of the human and robot columns, each in the order of its number.

    Columns are matched by name, never by position: ``human_1,human_0`` reads as written.
    """
    if [h.strip() for h in header[:3]] != list(KEY_COLUMNS):
        raise ValueError(
            f"Cannot read {path}: expected the header to start with task,demo,t, got "
            f"{','.join(header[:3])!r}"
        )
    if not any(h.strip().startswith("human_") for h in header[3:]):
        raise ValueError(
            f"Cannot read {path}: expected human_* columns (at least one) and robot_* columns "
            f"after task,demo,t, got {header[3:]}"
        )
    order = column_order([h.strip() for h in header[2:]], path)  # t, human_*, robot_*
    return [2 + j for j in order["human"]], [2 + j for j in order["robot"]]


def check_task_name(name: object) -> str:
    """A task name that survives a CSV round trip: text, no edge spaces, no line breaks."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"Expected task names as non-empty text, got {name!r}")
    if name != name.strip() or any(c in name for c in "\r\n"):
        raise ValueError(
            f"Expected task names without leading or trailing spaces or line breaks, got {name!r}"
        )
    return name


def read_demonstrations(path: str | os.PathLike[str]) -> dict[str, list[Demonstration]]:
    """Demonstrations grouped by task from a CSV file in the layout of the module doc.

    Returns
    -------
    dict of task name -> list of Demonstration, in order of first appearance.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        Wrong header, a non-numeric or missing cell (with its line number), or a trial
        that is not a valid :class:`Demonstration` (e.g. times not increasing).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"Expected a demonstration file, got the directory {path}")
    if not path.exists():
        raise FileNotFoundError(f"No such demonstration file: {path}")
    rows: dict[tuple[str, str], list[tuple[int, list[str]]]] = {}
    try:
        with path.open(encoding="utf-8-sig", newline="") as fh:  # -sig: spreadsheets' BOM
            lines = (line for line in fh if not line.lstrip().startswith("#"))
            reader = csv.reader(lines)
            header = next(reader, None)
            if header is None:
                raise ValueError(f"Cannot read {path}: the file is empty")
            human, robot = _split_header(header, path)
            for number, row in enumerate(reader, start=2):
                if not row:
                    continue
                if len(row) != len(header):
                    raise ValueError(
                        f"Cannot read {path}: line {number} has {len(row)} cells, the header "
                        f"{len(header)}"
                    )
                rows.setdefault((row[0], row[1].strip()), []).append((number, row))
    except csv.Error as exc:
        raise ValueError(f"Cannot read {path}: not a CSV table ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"Cannot read {path}: not a text (UTF-8) file ({exc.reason})") from exc
    out: dict[str, list[Demonstration]] = {}
    for (task, label), trial in rows.items():
        try:
            values = np.array([[float(row[i]) for i in [2, *human, *robot]] for _, row in trial])
        except ValueError as exc:
            raise ValueError(
                f"Cannot read {path}: a non-numeric cell in task {task!r}, demo {label!r} "
                f"(lines {trial[0][0]}-{trial[-1][0]}): {exc}"
            ) from exc
        try:
            demo = Demonstration(
                values[:, 0],
                values[:, 1 : 1 + len(human)],
                values[:, 1 + len(human) :] if robot else None,
            )
        except ValueError as exc:
            raise ValueError(f"Cannot read {path}: task {task!r}, demo {label!r}: {exc}") from exc
        out.setdefault(task, []).append(demo)
    if not out:
        raise ValueError(f"Cannot read {path}: no samples after the header")
    return out


def write_demonstrations(
    path: str | os.PathLike[str], demos_by_task: Mapping[str, Sequence[Demonstration]]
) -> Path:
    """Write demonstrations grouped by task as one CSV file (atomically); returns the path."""
    path = Path(path)
    items = [(task, d) for task, demos in demos_by_task.items() for d in demos]
    if not items:
        raise ValueError("Expected at least one demonstration to write")
    n_human, n_robot = items[0][1].n_human, items[0][1].n_robot
    header = list(KEY_COLUMNS) + [f"human_{i}" for i in range(n_human)]
    header += [f"robot_{j}" for j in range(n_robot)]

    text = stdio.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(header)
    counters: dict[str, int] = {}
    for task, demo in items:
        check_task_name(task)
        if (demo.n_human, demo.n_robot) != (n_human, n_robot):
            raise ValueError(
                f"Expected every demonstration with ({n_human}, {n_robot}) DoFs, got "
                f"({demo.n_human}, {demo.n_robot}) in task {task!r}"
            )
        label = counters.get(task, 0)
        counters[task] = label + 1
        for j in range(demo.n_steps):
            cells = [demo.t[j], *demo.human[j], *demo.robot[j]]
            writer.writerow([task, label, *(repr(float(c)) for c in cells)])
    data = text.getvalue().encode("utf-8")
    archive.atomic_write(path, lambda handle: handle.write(data))
    return path
