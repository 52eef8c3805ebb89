"""The command line's file policy: what ``-o`` names, and what may be written where.

- ``-o OUT`` names a set of files ``OUT.<suffix>`` (e.g. ``OUT.csv`` and ``OUT.png``). A
  suffix of ``OUT`` that is one of them is dropped first (``-o beliefs.csv`` writes
  ``beliefs.csv`` and ``beliefs.png``); any other suffix is kept (``-o run.v2`` writes
  ``run.v2.csv``), so no suffix of yours is ever swapped for ours.
- An output never resolves to an input of the same command (the same path or the same file
  through a link): refused with one line, whatever ``--force`` says.
- An existing output is replaced only with ``--force``; the folder an output goes into must
  exist (a mistyped folder is not created).
- ``phasefilter demo --out DIR`` writes into ``DIR`` (created if missing); a folder that
  already holds files and no earlier demo's output (its marker :data:`DEMO_MARKER`) needs
  ``--force``.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable
from pathlib import Path

#: The file ``phasefilter demo`` leaves in its folder, so a later demo may replace it.
DEMO_MARKER = ".phasefilter-demo"


class UsageError(ValueError):
    """A command-line argument that does not make sense (reported in one line)."""


def input_file(name: str | os.PathLike[str], what: str = "input", implied: str = "") -> Path:
    """``name`` as an existing file; ``FileNotFoundError`` / ``UsageError`` otherwise.

    ``implied``: a suffix the file may have without ``name`` saying it (``--library lib``
    reads ``lib.npz``, as ``save`` wrote it).
    """
    path = Path(name)
    if implied and not path.exists() and path.with_name(path.name + implied).is_file():
        path = path.with_name(path.name + implied)
    if path.is_dir():
        raise UsageError(f"the {what} {path} is a directory; expected a file")
    if not path.exists():
        raise FileNotFoundError(f"No such {what} file: {path}")
    return path


def output_files(out: str | os.PathLike[str], suffixes: Iterable[str]) -> list[Path]:
    """The files ``-o OUT`` names, one per suffix (see the module docstring)."""
    suffixes = list(suffixes)
    out = Path(out)
    if out.is_dir():
        raise UsageError(f"-o {out} is a directory; expected a file name (e.g. {out / 'run'})")
    if out.suffix in suffixes:
        out = out.with_suffix("")
    return [out.with_name(out.name + suffix) for suffix in suffixes]


def _same(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_outputs(outputs: Iterable[Path], inputs: Iterable[Path], force: bool) -> None:
    """Refuse outputs that are inputs, sit in a missing folder, or exist without ``force``."""
    inputs = [Path(p) for p in inputs]
    for out in outputs:
        for source in inputs:
            if _same(out, source):
                raise UsageError(f"refusing to write {out}: it is the input {source}")
        if out.is_dir():
            raise UsageError(f"the output {out} is a directory; expected a file name")
        if not out.parent.is_dir():
            raise UsageError(f"the folder {out.parent} of the output {out} does not exist")
        if out.exists() and not force:
            raise UsageError(f"{out} exists; pass --force to replace it")


def check_demo_folder(folder: Path, force: bool) -> None:
    """Refuse a demo folder that is a file, or holds files but no earlier demo's marker."""
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"the demo folder {folder} is a file; expected a folder")
    ours = (folder / DEMO_MARKER).exists()
    if folder.is_dir() and any(folder.iterdir()) and not ours and not force:
        raise UsageError(
            f"{folder} holds files that are not an earlier demo's; pass --force to write there "
            "anyway"
        )


def verify(args: argparse.Namespace) -> bool:
    """Whether to verify the checksums of the .npz files read (not ``--no-verify``)."""
    return not getattr(args, "no_verify", False)
