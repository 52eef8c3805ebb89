"""The package's layers hold: the import-linter contract, and no circle among its modules.

Both read every import, lazy (inside a function) and ``TYPE_CHECKING`` ones included, so a
module cannot reach up a layer by hiding the import.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of the module import graph (sizes > 1)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def _module_edges(graph: grimp.ImportGraph) -> dict[str, set[str]]:
    """Every module's imports, less those of a package's ``__init__`` of its own modules.

    A package that re-exports its modules' names imports them; a module that imports a
    sibling through the package is then in a loop with it that Python resolves and that is
    no dependency between the modules. Every other import stays.
    """
    return {
        module: {
            imported
            for imported in graph.find_modules_directly_imported_by(module)
            if not imported.startswith(module + ".")
        }
        for module in graph.modules
    }


def test_no_module_imports_itself_round_a_circle():
    assert _strongly_connected(_module_edges(grimp.build_graph("phasefilter"))) == []


def test_the_circle_finder_finds_a_circle():
    graph = grimp.ImportGraph()
    for name in ("p", "p.a", "p.b", "p.c"):
        graph.add_module(name)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p.c")
    assert _strongly_connected(_module_edges(graph)) == []
    graph.add_import(importer="p.c", imported="p.a")
    assert _strongly_connected(_module_edges(graph)) == [["p.a", "p.b", "p.c"]]


def test_the_import_linter_contracts_are_kept():
    """In its own process: import-linter configures logging with ``dictConfig``, which
    disables every logger that exists (the live service's too, for the tests after it)."""
    script = (
        "import sys; from importlinter.cli import lint_imports; "
        f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, no_cache=True))"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.parametrize("layer", ["_core", "model"])
def test_the_ground_floors_import_nothing_above_them(layer):
    graph = grimp.build_graph("phasefilter")
    allowed = {"_core"} if layer == "_core" else {"_core", "model"}
    for module in graph.find_children(f"phasefilter.{layer}") | {f"phasefilter.{layer}"}:
        for imported in graph.find_modules_directly_imported_by(module):
            if imported.startswith("phasefilter."):
                assert imported.split(".")[1] in allowed, (module, imported)
