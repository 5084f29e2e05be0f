"""``coin-warp synth`` and ``coin-warp import`` through their argument parsers."""
from __future__ import annotations

import argparse

import coin_warp.body
import pytest

from coin_warp.data import cli
from coin_warp.data.observations import Observations


def run_command(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="coin-warp")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.run(args)


@pytest.fixture
def test_body(monkeypatch, joint_body):
    monkeypatch.setattr(coin_warp.body, "load_body_model", lambda path=None, **kw: joint_body)
    return joint_body


def test_synth_command(tmp_path, test_body, capsys):
    out = tmp_path / "seq"
    assert run_command(["synth", "--out", str(out), "--seed", "4", "--motion", "side_step", "--camera", "panning", "--frames", "40", "--points", "800"]) == 0
    obs = Observations.load(out / "observations.npz")
    assert obs.num_frames == 40 and obs.scene_points.shape == (800, 3)
    assert (out / "preview.png").is_file() and (out / "ground_truth.npz").is_file()
    assert "observations:" in capsys.readouterr().out
