"""scripts/heading_error_study.py: the detector's heading error in a window's two canonical headings."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle


def _about_y(degrees) -> np.ndarray:
    a = np.radians(np.asarray(degrees, dtype=np.float64))
    return np.stack([np.zeros_like(a), a, np.zeros_like(a)], -1)


def _sequence(true_yaw_deg, error_deg):
    """A truth turning by ``true_yaw_deg`` (static world camera) and a detector off by ``error_deg``."""
    T = len(true_yaw_deg)
    truth = SimpleNamespace(global_orient=_about_y(true_yaw_deg), cam_to_world=np.tile(np.eye(4), (T, 1, 1)))
    detected = axis_angle_to_matrix(torch.as_tensor(_about_y(np.asarray(true_yaw_deg) + error_deg)))
    obs = SimpleNamespace(smpl_global_orient=matrix_to_axis_angle(detected).numpy())
    return obs, truth


def test_a_constant_offset_shows_in_both_headings_and_a_zero_mean_swing_only_in_the_first(load_script):
    study = load_script("heading_error_study")
    T = 300
    turning = np.linspace(0.0, 200.0, T)  # a turn of 200 degrees: its windows' headings spread
    obs, truth = _sequence(turning, np.full(T, 3.0))
    windows = study.study_sequence(obs, truth, 128, 16)["windows"]
    assert [w["start"] for w in windows] == [0, 112, 172]
    for w in windows:
        assert w["first_frame_error_deg"] == pytest.approx(3.0, abs=0.01)
        assert w["mean_heading_error_deg"] == pytest.approx(3.0, abs=0.05)
    # a swing of +-5 degrees with a 40-frame period, starting at its crest: frame 0 is off by 5
    # degrees, the mean over a window of whole periods nearly not
    swing = 5.0 * np.cos(2 * np.pi * np.arange(T) / 40.0)
    obs, truth = _sequence(np.zeros(T), swing)
    result = study.study_sequence(obs, truth, 120, 16)
    first = result["windows"][0]
    assert first["first_frame_error_deg"] == pytest.approx(5.0, abs=0.01)
    assert first["mean_heading_error_deg"] < 0.1 and first["true_heading_resultant"] == pytest.approx(1.0)
    assert study.autocorrelation([result["error"]], 20) == pytest.approx(-1.0, abs=0.05)
    assert study.autocorrelation([result["error"]], 40) == pytest.approx(1.0, abs=0.05)


def test_it_writes_the_report_of_a_benchmark_folder(load_script, tmp_path, capsys):
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    root = tmp_path / "bench"
    for seed, motion in ((3, "walk"), (4, "turn")):
        spec = SequenceSpec(seed=seed, motion=motion, camera="static", num_frames=80, num_points=200)
        write_sequence(root / f"s{seed}", spec, picture=False)
    out = tmp_path / "report.json"
    args = [str(root), "--window", "48", "--overlap", "8", "--out", str(out)]
    assert load_script("heading_error_study").main(args) == 0
    report = json.loads(out.read_text())
    assert set(report["sequences"]) == {"s3", "s4"}
    assert report["canonical_heading_error_deg"]["first"]["n"] == len(report["sequences"]["s3"]) * 2
    assert report["error_std_deg"] > 0 and set(report["autocorrelation"]) == {"1", "2", "5", "10", "20", "40"}
    assert "canonical heading error [deg], window mean" in capsys.readouterr().out


def test_a_folder_without_sequences_is_named(load_script, tmp_path):
    with pytest.raises(SystemExit, match="observations.npz"):
        load_script("heading_error_study").main([str(tmp_path)])
