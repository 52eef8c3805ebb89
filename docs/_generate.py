"""Pages the docs build writes from the repository: results, tutorials, benchmark tables.

Used by ``conf.py`` at every build and by the tests (``tests/docs/test_docs.py``), so both see
the same pages. Nothing here is copied by hand: each results page *includes* the committed
``experiments/results/NAME.md``, with the command that reproduces it and the date, commit and
machine of its run (the run's own stamp where the file has one, else the commit that last
changed the file).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
RESULTS = ROOT / "experiments" / "results"
NOTEBOOKS = ROOT / "notebooks"

#: Results tables shown on the performance page rather than as results of an experiment.
PERFORMANCE = ("timing", "timing_1thread", "soak", "soak_live")
#: What each experiment's page is about, in the order of the results index.
EXPERIMENTS = {
    "calibration": "Are the online filters' stds honest? Phase coverage on five kinds of stream.",
    "calibration_defaults": "The same with a library fitted with no arguments.",
    "calibration_forecast": "The same with a forecast-checked library (noise_time='forecast').",
    "latent_onset": "Clocks started before the movement: the estimators' latent onsets.",
    "spike": "One glitch of 100x the range, in the rest or the movement: the clean twin.",
    "time_warp": "Speed that changes within a movement: the grid against the Kalman filter.",
    "nuisi": "NuiSI v2, real recorded people: recognition and forecasts.",
    "nuisi_authors-only_noise-scale4": "NuiSI, the authors' protocol, with 4x the sensor noise.",
    "nuisi_authors-only_noise-time0": "NuiSI, the authors' protocol, without timing tempering.",
    "nuisi_mixture": "NuiSI: the Gaussian-sum estimator's variants.",
    "nuisi_timing": "NuiSI: what the timing evidence can tell, on left-out and test people.",
    "task_confidence": "NuiSI: how honest the task probabilities are.",
    "smoothing": "Smoothing a recorded session against the online filter.",
    "reaction_time": "The closed loop: how much sooner the arm hands over.",
    "fig4_screwdriver": "The paper's Fig. 4: hold screwdriver, leave-one-out.",
    "fig5_handover": "The paper's Fig. 5: plate handover, leave-one-out.",
    "alpha_samples": "How many alpha grid points are enough.",
}
#: Benchmark tables written by ``experiments/bench_*.py --out`` (shown if committed).
BENCHMARKS = (
    "bench_update",
    "bench_kernel",
    "bench_serve",
    "bench_smoother",
    "bench_fit",
    "bench_recognize",
)


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=20, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


def provenance(path: Path) -> str:
    """The date, commit and machine of a committed results file, as one markdown line."""
    text = path.read_text()
    stamp = re.search(r"^Run: .*$", text, re.M)
    if stamp:
        return stamp.group(0)
    last = _git("log", "-1", "--format=%h %cs", "--", str(path.relative_to(ROOT)))
    if last:
        commit, date = last.split()
        return (
            f"Committed {date} in {commit}; the file predates run stamps, so its machine is "
            "the project's benchmark machine of that date (2 cores, x86-64, Linux)."
        )
    return "Not committed yet."


def command_of(path: Path) -> str:
    """The command line a results file says reproduces it ('' if it names none)."""
    found = re.search(r"Command: `([^`]+)`", path.read_text())
    if not found:
        return ""
    # older tables name the script's path, which does not import its package: the module
    return re.sub(r"python experiments/(\w+)\.py", r"python -m experiments.\1", found.group(1))


def title_of(path: Path) -> str:
    first = path.read_text().splitlines()[0] if path.read_text() else path.stem
    return first.lstrip("# ").strip() or path.stem


def results_pages() -> dict[str, str]:
    """Page name -> MyST text of every results page (and the index)."""
    pages: dict[str, str] = {}
    names = [n for n in EXPERIMENTS if (RESULTS / f"{n}.md").exists()]
    names += sorted(
        p.stem
        for p in RESULTS.glob("*.md")
        if p.stem not in EXPERIMENTS
        and p.stem not in PERFORMANCE
        and p.stem not in BENCHMARKS
        and not p.stem.startswith("bench_")
    )
    listing = []
    for name in names:
        path = RESULTS / f"{name}.md"
        about = EXPERIMENTS.get(name, "")
        command = command_of(path)
        listing.append(f"- [{title_of(path)}]({name}.md)" + (f": {about}" if about else ""))
        pages[name] = "\n".join(
            [
                f"# {title_of(path)}",
                "",
                about,
                "",
                f"Reproduce: `{command}`" if command else "",
                "",
                provenance(path),
                "",
                f"```{{include}} ../../experiments/results/{name}.md",
                ":start-line: 1",
                ":relative-images:",
                "```",
                "",
            ]
        )
    index = [
        "# Results",
        "",
        "One page per experiment. Each shows the committed table of its last run, included from",
        "`experiments/results/`, with the command that reproduces it (`make experiments` reruns",
        "them all) and the date, commit and machine of the run.",
        "",
        *listing,
        "",
        "```{toctree}",
        ":hidden:",
        "",
        *names,
        "```",
        "",
    ]
    pages["index"] = "\n".join(index)
    return pages


def bench_tables() -> str:
    """The committed benchmark tables, each with its provenance (or what to run)."""
    parts = []
    for name in BENCHMARKS:
        path = RESULTS / f"{name}.md"
        if path.exists():
            parts += [
                f"### {title_of(path)}",
                "",
                provenance(path),
                "",
                f"```{{include}} ../experiments/results/{name}.md",
                ":start-line: 1",
                "```",
                "",
            ]
        else:
            parts += [
                f"### `{name}`",
                "",
                f"No committed table: run `python -m experiments.{name} --out`.",
                "",
            ]
    return "\n".join(parts)


def tutorial_pages() -> dict[str, str]:
    """Tutorial file name -> notebook source path (copied into ``docs/tutorials``)."""
    return {p.name: str(p) for p in sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb"))}


def tutorials_index() -> str:
    lines = [
        "# Tutorials",
        "",
        "The notebooks in `notebooks/`, each built from its paired percent script",
        "(`make notebooks-build`); `make notebooks` opens them in JupyterLab.",
        "",
        "```{toctree}",
        ":maxdepth: 1",
        "",
        *(Path(name).stem for name in tutorial_pages()),
        "```",
        "",
    ]
    return "\n".join(lines)


#: The sub-packages the reference documents module by module (``_core`` is private).
PACKAGES = (
    "phasefilter.model",
    "phasefilter.training",
    "phasefilter.inference",
    "phasefilter.io",
    "phasefilter.live",
    "phasefilter.sim",
    "phasefilter.baselines",
    "phasefilter.testing",
    "phasefilter.cli",
)


def public_modules() -> list[str]:
    """Every public module of the package, dotted, in layout order (plotting last)."""
    out = []
    for package in PACKAGES:
        folder = ROOT / Path(*package.split("."))
        out.append(package)
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
                if len(parts) == len(package.split(".")):
                    continue
            if any(part.startswith("_") for part in parts):
                continue
            out.append(".".join(parts))
    out.append("phasefilter.plotting")
    return out


def module_page(module: str) -> str:
    """ReST text of one module's reference page (a package's: its docstring only)."""
    is_package = (ROOT / Path(*module.split(".")) / "__init__.py").exists()
    lines = [f"``{module}``", "=" * (len(module) + 4), "", f".. automodule:: {module}"]
    if not is_package:
        lines += ["   :members:", "   :show-inheritance:"]
    return "\n".join(lines) + "\n"


def reference_index() -> str:
    """MyST text of the module list (included by ``api.md``)."""
    modules = public_modules()
    lines = ["```{toctree}", ":maxdepth: 1", "", *(f"api/{m}" for m in modules), "```", ""]
    return "\n".join(lines)


def _write(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def write_all() -> None:
    """Write every generated page into ``docs/`` (only files whose text changed)."""
    results = DOCS / "results"
    results.mkdir(exist_ok=True)
    for name, text in results_pages().items():
        _write(results / f"{name}.md", text)
    _write(DOCS / "bench_tables.md", bench_tables())
    tutorials = DOCS / "tutorials"
    tutorials.mkdir(exist_ok=True)
    for name, source in tutorial_pages().items():
        target = tutorials / name
        if not target.exists() or target.read_bytes() != Path(source).read_bytes():
            shutil.copyfile(source, target)
    _write(tutorials / "index.md", tutorials_index())
    api = DOCS / "api"
    api.mkdir(exist_ok=True)
    for module in public_modules():
        _write(api / f"{module}.rst", module_page(module))
    _write(DOCS / "api_modules.md", reference_index())
