"""Turn the percent-format tutorials into executed ``.ipynb`` notebooks (outputs included).

Run: ``python notebooks/build.py`` (``make notebooks-build``). Each ``notebooks/NN_*.py`` is
read with jupytext, executed with nbclient in a fresh kernel (figures inline) and written
beside it as ``NN_*.ipynb``, so they render on a code host. The ``.py`` file is the source:
edit it and rebuild; ``tests/docs/test_notebooks.py`` fails when a committed notebook no longer
matches its source.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def sources() -> list[Path]:
    """The tutorial sources, in order."""
    return sorted(p for p in HERE.glob("[0-9][0-9]_*.py"))


def to_notebook(source: Path):
    """The unexecuted notebook of a percent script (jupytext)."""
    import jupytext

    notebook = jupytext.read(source)
    notebook.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    notebook.metadata.pop("jupytext", None)
    return notebook


def execute(notebook, cwd: Path, timeout: int = 600):
    """Run every cell in a fresh kernel with inline figures; raises on the first error."""
    from nbclient import NotebookClient

    client = NotebookClient(
        notebook, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": cwd}}
    )
    before = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"  # the kernel's
    try:
        client.execute()
    finally:
        if before is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = before
    return notebook


def code_cells(notebook) -> list[str]:
    """The sources of the code cells (what staleness is judged by)."""
    return [c.source.strip() for c in notebook.cells if c.cell_type == "code"]


def main(argv: list[str] | None = None) -> int:
    """Build every notebook (or those named in ``argv``)."""
    import nbformat

    names = set(argv or [])
    for source in sources():
        if names and source.stem not in names:
            continue
        notebook = execute(to_notebook(source), HERE)
        target = source.with_suffix(".ipynb")
        nbformat.write(notebook, target)
        print(f"wrote {target.relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
