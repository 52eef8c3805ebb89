"""The demo command end to end (slow: it runs the simulated arm)."""

import pytest

from phasefilter.cli import main

pytestmark = pytest.mark.slow


def test_demo_command_writes_figures_and_recognises(tmp_path, capsys):
    assert main(["demo", "--toy", "--out", str(tmp_path), "--seed", "0"]) == 0
    out = capsys.readouterr().out
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 10_000 for p in pngs)
    for name in ("plate_handover", "screw_handover", "hold_screwdriver"):
        assert f"true {name:<17} -> recognised {name}" in out


def test_sim_demo_writes_gif_strip_and_belief_plots(tmp_path, capsys):
    import pytest

    pytest.importorskip("pybullet")
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for name in ("plate_handover", "screw_handover", "hold_screwdriver"):
        for pattern in (f"handover_{name}.gif", f"strip_{name}.png", f"belief_{name}.png"):
            assert (tmp_path / pattern).stat().st_size > 5_000
        assert f"| {name} | {name} |" in out  # recognised correctly
