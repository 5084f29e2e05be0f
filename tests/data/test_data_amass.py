"""The AMASS loader on a file written in AMASS's layout (SMPL-H poses, Z-up, 60 fps)."""

from __future__ import annotations

import numpy as np
import pytest
from data_fixtures import write_amass_file

from coin_warp.data.amass import load_amass_motion
from coin_warp.data.synth.motions import generate_motion
from coin_warp.validate import InputError


def test_amass_round_trip(tmp_path, joint_body):
    clip = generate_motion("walk", 61, np.random.default_rng(0), body=joint_body, fps=60.0)
    write_amass_file(tmp_path / "walk_poses.npz", clip, joint_body)
    loaded = load_amass_motion(tmp_path / "walk_poses.npz", body=joint_body)
    assert loaded.fps == 30.0 and loaded.num_frames == 31 and loaded.kind == "amass"
    np.testing.assert_allclose(loaded.joints, clip.joints[::2], atol=2e-4)  # Y-up again, at 30 fps
    np.testing.assert_allclose(loaded.body_pose[:, 21:], 0.0)  # SMPL's hand joints at rest
    assert loaded.contacts.any()
    cropped = load_amass_motion(
        tmp_path / "walk_poses.npz", body=joint_body, start_frame=5, max_frames=10, betas="zero"
    )
    assert cropped.num_frames == 10 and (cropped.betas == 0).all()


def test_amass_resampling_from_an_odd_rate(tmp_path, joint_body):
    clip = generate_motion("walk", 101, np.random.default_rng(1), body=joint_body, fps=50.0)
    write_amass_file(tmp_path / "smplx.npz", clip, joint_body, fps_key="mocap_frame_rate")
    loaded = load_amass_motion(tmp_path / "smplx.npz", body=joint_body)
    assert loaded.num_frames == 61  # 2 s at 30 fps
    np.testing.assert_allclose(loaded.joints[::3], clip.joints[::5], atol=2e-4)  # shared instants
    step = np.linalg.norm(np.diff(loaded.joints[:, 0], axis=0), axis=1)
    assert step.max() < 0.1  # smooth, no jumps from interpolation


def test_amass_errors(tmp_path):
    np.savez(tmp_path / "bad.npz", poses=np.zeros((5, 156)))
    with pytest.raises(InputError, match="missing"):
        load_amass_motion(tmp_path / "bad.npz", body=object())
    with pytest.raises(FileNotFoundError):
        load_amass_motion(tmp_path / "none.npz")
