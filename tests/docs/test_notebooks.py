"""The tutorials: every percent source runs, and its committed .ipynb is current and runs.

``notebooks/NN_*.py`` are the sources (readable diffs); ``notebooks/NN_*.ipynb`` are built
from them with outputs by ``python notebooks/build.py`` (jupytext + nbclient). A notebook
whose code cells differ from its source is stale and fails here.
"""

import runpy
import sys
from pathlib import Path

import matplotlib
import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parents[2] / "notebooks"
sys.path.insert(0, str(NOTEBOOK_DIR))
import build  # noqa: E402

SOURCES = build.sources()
NUISI = NOTEBOOK_DIR.parents[1] / "shared" / "data" / "nuisi_v2" / "nuisi_v2.npz"


@pytest.mark.slow
@pytest.mark.parametrize("path", SOURCES, ids=[p.stem for p in SOURCES])
def test_notebook_source_runs(path, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    if NUISI.exists():
        monkeypatch.setenv("NUISI_V2", str(NUISI))
    namespace = runpy.run_path(str(path), run_name="__main__")
    import matplotlib.pyplot as plt

    if namespace.get("SKIP_REASON"):
        assert not plt.get_fignums()
        pytest.skip(namespace["SKIP_REASON"])

    assert plt.get_fignums(), "a tutorial should draw at least one figure"
    plt.close("all")


@pytest.mark.parametrize("path", SOURCES, ids=[p.stem for p in SOURCES])
def test_committed_notebook_is_current_and_has_figures(path):
    import nbformat

    committed = path.with_suffix(".ipynb")
    assert committed.exists(), f"run python notebooks/build.py to create {committed.name}"
    notebook = nbformat.read(committed, as_version=4)
    assert build.code_cells(notebook) == build.code_cells(build.to_notebook(path)), (
        f"{committed.name} is stale: rebuild it with python notebooks/build.py"
    )
    images = [
        o
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.outputs
        if "image/png" in o.get("data", {})
    ]
    assert images, "the committed notebook should show its figures"
    errors = [
        o
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.get("output_type") == "error"
    ]
    assert not errors


@pytest.mark.slow
def test_one_notebook_executes_in_a_kernel(tmp_path):
    """nbclient runs the built notebook in a fresh kernel (the route JupyterLab takes)."""
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    notebook = build.execute(build.to_notebook(SOURCES[0]), tmp_path)
    outputs = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs]
    assert any("image/png" in o.get("data", {}) for o in outputs)


def test_there_are_notebooks():
    assert SOURCES
