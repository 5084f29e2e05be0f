"""``coin-warp synth`` and ``coin-warp import`` through their argument parsers."""

from __future__ import annotations

import pytest
from data_fixtures import run_command

import coin_warp.body
from coin_warp.data.observations import Observations


@pytest.fixture
def test_body(monkeypatch, joint_body):
    monkeypatch.setattr(coin_warp.body, "load_body_model", lambda path=None, **kw: joint_body)
    return joint_body


def test_synth_command(tmp_path, test_body, capsys):
    out = tmp_path / "seq"
    assert (
        run_command(
            [
                "synth",
                "--out",
                str(out),
                "--seed",
                "4",
                "--motion",
                "side_step",
                "--camera",
                "panning",
                "--frames",
                "40",
                "--points",
                "800",
            ]
        )
        == 0
    )
    obs = Observations.load(out / "observations.npz")
    assert obs.num_frames == 40 and obs.scene_points.shape == (800, 3)
    assert (out / "preview.png").is_file() and (out / "ground_truth.npz").is_file()
    assert "observations:" in capsys.readouterr().out


def test_synth_from_amass(tmp_path, test_body):
    import numpy as np
    from data_fixtures import write_amass_file

    from coin_warp.data.synth.motions import generate_motion
    from coin_warp.data.synth.simulate import GroundTruth

    clip = generate_motion("turn", 50, np.random.default_rng(0), body=test_body, fps=60.0)
    write_amass_file(tmp_path / "m.npz", clip, test_body)
    out = tmp_path / "seq"
    assert (
        run_command(
            [
                "synth",
                "--out",
                str(out),
                "--amass",
                str(tmp_path / "m.npz"),
                "--camera",
                "orbiting",
                "--points",
                "0",
                "--no-picture",
                "--clean",
            ]
        )
        == 0
    )
    gt = GroundTruth.load(out / "ground_truth.npz")
    assert gt.motion_kind == "amass" and gt.joints.shape == (25, 24, 3)
    assert not Observations.load(out / "observations.npz").has_scene
