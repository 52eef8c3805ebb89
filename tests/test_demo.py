from phasefilter.cli import main


def test_demo_command_writes_figures_and_recognises(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--seed", "0"]) == 0
    out = capsys.readouterr().out
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 10_000 for p in pngs)
    for name in ("plate_handover", "screw_handover", "hold_screwdriver"):
        assert f"true {name:<17} -> recognised {name}" in out
