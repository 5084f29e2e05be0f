"""The README's first command: ``coin-warp demo`` runs end to end and writes what it says."""

import pytest

from coin_warp.cli import main


@pytest.mark.slow
def test_demo_writes_its_pictures(tmp_path, capsys, one_torch_thread):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "40", "--device", "cpu", "--fit-steps", "2"]) == 0
    written = ("body.png", "walk.npz", "hsr_scale.png", "coin_sds.png", "prior_samples/samples.png")
    fitted = ("fit/run/result.npz", "fit/run/export/overlay.mp4", "fit/run/export/motion.glb", "fit/run/report.html")
    for name in written + fitted:
        assert (out / name).is_file(), name
    printed = capsys.readouterr().out
    assert "== 8. COIN-SDS" in printed and "mean joint acceleration" in printed
    assert "== 9. The COIN fitter" in printed and "W-MPJPE" in printed
