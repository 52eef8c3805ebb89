"""Sphinx configuration of the phasefilter manual (``make docs``)."""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS))
sys.path.insert(0, str(DOCS.parent))

import _generate  # noqa: E402

import phasefilter  # noqa: E402

_generate.write_all()

project = "phasefilter"
author = "the phasefilter developers"
copyright = "2026, the phasefilter developers"
release = phasefilter.__version__
version = release

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "SPEC.md", "data.md", "bench_tables.md", "api_modules.md"]
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3

# The tutorials are executed at build by `make docs` (nb_execution_mode=force on the command
# line); the test build shows the committed outputs, which tests/docs/test_notebooks.py keeps
# current.
nb_execution_mode = "off"
nb_execution_timeout = 600
nb_execution_raise_on_error = True

autosummary_generate = False
autodoc_default_options = {"show-inheritance": True}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_rtype = False
# Attributes as fields of their class, not as objects of their own (a property of the same
# name is documented once, by autodoc).
napoleon_use_ivar = True

# Objects stay out of the navigation tree (it would hold every method of every module).
toc_object_entries = False

html_theme = "furo"
html_title = f"phasefilter {release}"
html_static_path: list[str] = []
# An unqualified name in a docstring (a shape like n_human, a class re-exported by its
# package) can match several documented objects; Sphinx then links the first, which is right.
suppress_warnings = ["myst.header", "ref.python"]
