"""Every benchmark the performance page names takes the ``--out`` it tells the user to give."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "docs"))
from _generate import BENCHMARKS  # noqa: E402

from experiments._common import write_bench  # noqa: E402


@pytest.mark.parametrize("name", BENCHMARKS)
def test_every_benchmark_takes_out(name, capsys):
    module = importlib.import_module(f"experiments.{name}")
    with pytest.raises(SystemExit) as stop:
        module.main(["--help"])
    assert stop.value.code == 0
    assert "--out [OUT]" in capsys.readouterr().out


def test_write_bench_writes_the_table_with_its_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    args = argparse.Namespace(out=tmp_path / "results", quick=False)
    write_bench(args, "bench_example", "An example", "| a |\n|---|\n| 1 |")
    text = (tmp_path / "results" / "bench_example.md").read_text()
    assert text.startswith("# An example\n\nCommand: `OPENBLAS_NUM_THREADS=1 python -m ")
    assert "| 1 |" in text and "Run: " in text
    assert "| 1 |" in capsys.readouterr().out  # printed as well
    quick = argparse.Namespace(out=tmp_path / "quick", quick=True)
    write_bench(quick, "bench_example", "An example", "x")  # a smoke run writes nothing
    assert not (tmp_path / "quick").exists()
