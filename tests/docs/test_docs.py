"""The manual: its code runs, its links resolve, every public name has a reference page,
and it speaks about the software as it is (no development history).

The Sphinx build itself (warnings as errors) is ``test_the_docs_build_without_a_warning``,
marked slow.
"""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

import phasefilter as pf

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS))
import _generate  # noqa: E402

#: The hand-written pages (generated ones include committed files and are built from them).
PAGES = sorted(
    [ROOT / "README.md", ROOT / "CHANGELOG.md"]
    + [p for p in DOCS.glob("*.md") if p.name not in ("api_modules.md", "bench_tables.md")]
)
#: Pages whose ```python blocks run, in order, in one namespace per page.
RUNNABLE = [ROOT / "README.md", *(DOCS / n for n in ("getting_started.md", "your_data.md"))]
RUNNABLE += [DOCS / n for n in ("estimators.md", "smoothing.md", "live.md")]

HISTORY = re.compile(
    r"\b(this|last|previous|next) round\b|\bround (one|two|three|\d+)\b|\bissue #?\d+|"
    r"\buntil this\b|\bbefore this (round|change)\b",
    re.I,
)


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("path", RUNNABLE, ids=lambda p: p.name)
def test_every_python_block_runs_as_written(path, tmp_path, monkeypatch):
    blocks = _blocks(path)
    assert blocks, f"{path.name} has no python block"
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__docs__"}
    for k, block in enumerate(blocks):
        if "phasefilter.live" in block:
            pytest.importorskip("pylsl")
        exec(compile(block, f"{path.name} block {k}", "exec"), namespace)


def test_the_history_finder_finds_history():
    for text in ("as this round showed", "since Last Round", "see issue 22", "issue #7"):
        assert HISTORY.search(text), text
    for text in ("a round trip", "the issue is the onset", "rounded to 2 digits"):
        assert not HISTORY.search(text), text


def _history_hits(paths):
    hits = []
    for path in paths:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if HISTORY.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    return hits


def test_no_development_history_in_the_readme_docs_or_docstrings():
    sources = sorted((ROOT / "phasefilter").rglob("*.py"))
    pages = [p for p in PAGES if p.name != "CHANGELOG.md"]
    assert _history_hits(pages + sources) == []


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300


LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def _generated_pages() -> set[str]:
    """Pages the build writes (relative to docs/, without suffix)."""
    names = {f"results/{n}" for n in _generate.results_pages()}
    names |= {f"tutorials/{Path(n).stem}" for n in _generate.tutorial_pages()} | {"tutorials/index"}
    names |= {f"api/{m}" for m in _generate.public_modules()}
    return names


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_every_internal_link_resolves(path):
    broken = []
    for found in LINK.finditer(path.read_text()):
        target = (found.group(1) or found.group(2)).split("#")[0]
        if not target or re.match(r"[a-z]+://|mailto:", target):
            continue
        resolved = (path.parent / target).resolve()
        rel = (
            resolved.relative_to(DOCS).with_suffix("").as_posix()
            if DOCS in resolved.parents
            else ""
        )
        if not resolved.exists() and rel not in _generated_pages():
            broken.append(target)
    assert broken == [], f"{path.name} links to missing files"


def test_every_toctree_entry_exists():
    generated = _generated_pages()
    for path in (p for p in PAGES if p.parent == DOCS):
        for block in re.findall(r"```\{toctree\}\n(.*?)```", path.read_text(), flags=re.S):
            for entry in block.splitlines():
                entry = entry.strip()
                if not entry or entry.startswith(":"):
                    continue
                assert (DOCS / f"{entry}.md").exists() or entry in generated, (path.name, entry)


def test_every_public_name_has_a_reference_page():
    api = (DOCS / "api.md").read_text()
    listed = set(re.findall(r"^   (\w+)$", api, flags=re.M))
    deprecated = {"PhasePosterior", "phase_posterior"}
    assert set(pf.__all__) - deprecated - listed == set()
    # and each is documented on its module's page (a module the reference lists)
    modules = set(_generate.public_modules())
    for name in set(pf.__all__) - deprecated:
        obj = getattr(pf, name)
        assert obj.__module__ in modules, (name, obj.__module__)


def test_every_public_module_imports_and_the_reference_names_each():
    modules = _generate.public_modules()
    for module in modules:
        if module.startswith(("phasefilter.sim", "phasefilter.live")):
            continue  # optional extras: covered by their own tests
        importlib.import_module(module)
    package_modules = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts)
        for p in (ROOT / "phasefilter").rglob("*.py")
        if not any(part.startswith("_") for part in p.relative_to(ROOT).parts)
    }
    assert package_modules - set(modules) == set()


def test_every_results_page_includes_its_table_with_command_and_provenance():
    pages = _generate.results_pages()
    assert set(pages) - {"index"}, "no results pages"
    for name, text in pages.items():
        if name == "index":
            continue
        assert f"../../experiments/results/{name}.md" in text
        assert "Reproduce: `" in text, name
        assert re.search(r"^(Run: |Committed \d{4}-\d\d-\d\d in [0-9a-f]+)", text, re.M), name


@pytest.mark.slow
def test_the_docs_build_without_a_warning(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-E",
            "-W",
            "--keep-going",
            "-q",
            "-b",
            "html",
            str(DOCS),
            str(tmp_path / "html"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "html" / "api" / "phasefilter.inference.online.html").exists()
