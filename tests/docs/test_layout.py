"""The design notes' layout tree names every module and folder of the package, and nothing else.

Also: no module is longer than 700 lines.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 700
DESIGN = ROOT / "docs" / "design.md"


def layout_tree() -> list[tuple[int, str]]:
    text = DESIGN.read_text()
    section = text[text.index("## Layout\n") :]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1)
    entries = []
    for line in block.splitlines():
        if line.strip():
            indent = len(line) - len(line.lstrip(" "))
            assert indent % 2 == 0, line
            entries.append((indent // 2, line.split()[0]))
    return entries


def tree_paths() -> set[str]:
    paths, stack = set(), []
    for depth, name in layout_tree():
        del stack[depth:]
        stack.append(name.rstrip("/"))
        paths.add("/".join(stack) + ("/" if name.endswith("/") else ""))
    return paths


def package_paths() -> set[str]:
    out = set()
    for path in (ROOT / "phasefilter").rglob("*"):
        rel = path.relative_to(ROOT).as_posix()
        if "__pycache__" in rel or path.name in ("__init__.py", "__main__.py", "py.typed"):
            continue
        if path.is_dir():
            out.add(rel + "/")
        elif path.suffix == ".py":
            out.add(rel)
    return out | {"phasefilter/"}


def test_the_layout_tree_names_exactly_the_package_modules():
    listed = {p for p in tree_paths() if p.startswith("phasefilter/")}
    actual = package_paths()
    assert sorted(actual - listed) == [], "modules missing from the layout in docs/design.md"
    assert sorted(listed - actual) == [], "docs/design.md names modules that do not exist"


def test_every_other_entry_of_the_tree_exists():
    for path in tree_paths():
        if not path.startswith("phasefilter/"):
            assert (ROOT / path).exists(), path
    folders = {p.name for p in (ROOT / "tests").iterdir() if p.is_dir() and "__" not in p.name}
    lines = DESIGN.read_text().splitlines()
    line = next(line for line in lines if line.startswith("tests/"))
    named = set(re.findall(r"(\w+)/", line.split(None, 1)[1]))
    assert folders == named


def test_no_module_is_longer_than_700_lines():
    long = {}
    for path in (ROOT / "phasefilter").rglob("*.py"):
        n_lines = len(path.read_text().splitlines())
        if n_lines > MAX_LINES:
            long[path.relative_to(ROOT).as_posix()] = n_lines
    assert long == {}
