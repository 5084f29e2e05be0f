"""The AMASS loader on a file written in AMASS's layout (SMPL-H poses, Z-up, 60 fps)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from coin_warp.data.amass import Z_UP_TO_Y_UP, load_amass_motion
from coin_warp.data.synth.motions import generate_motion
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from coin_warp.validate import InputError


def _write_amass(path, clip, body, fps_key="mocap_framerate"):
    """Store a Y-up MotionClip as AMASS would: Z-up, SMPL-H's 52 joints, 16 betas."""
    T = clip.num_frames
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    pelvis_rest = body.joints(t(clip.betas[None]), t(np.zeros((1, 3))), t(np.zeros((1, 69))), backend="torch")[0, 0].double().numpy()
    R_go = axis_angle_to_matrix(torch.as_tensor(clip.global_orient, dtype=torch.float64)).numpy()
    go_z = matrix_to_axis_angle(torch.from_numpy(Z_UP_TO_Y_UP.T @ R_go)).numpy()
    trans_z = (clip.transl.astype(np.float64) + pelvis_rest) @ Z_UP_TO_Y_UP - pelvis_rest
    poses = np.zeros((T, 156))
    poses[:, :3] = go_z
    poses[:, 3:66] = clip.body_pose[:, :21].reshape(T, 63)
    betas = np.zeros(16)
    betas[:10] = clip.betas
    np.savez(path, poses=poses, trans=trans_z, betas=betas, gender="neutral", **{fps_key: np.array(clip.fps)})


def test_amass_round_trip(tmp_path, joint_body):
    clip = generate_motion("walk", 61, np.random.default_rng(0), body=joint_body, fps=60.0)
    _write_amass(tmp_path / "walk_poses.npz", clip, joint_body)
    loaded = load_amass_motion(tmp_path / "walk_poses.npz", body=joint_body)
    assert loaded.fps == 30.0 and loaded.num_frames == 31 and loaded.kind == "amass"
    np.testing.assert_allclose(loaded.joints, clip.joints[::2], atol=2e-4)  # Y-up again, at 30 fps
    np.testing.assert_allclose(loaded.body_pose[:, 21:], 0.0)  # SMPL's hand joints at rest
    assert loaded.contacts.any()
    cropped = load_amass_motion(tmp_path / "walk_poses.npz", body=joint_body, start_frame=5, max_frames=10, betas="zero")
    assert cropped.num_frames == 10 and (cropped.betas == 0).all()


def test_amass_resampling_from_an_odd_rate(tmp_path, joint_body):
    clip = generate_motion("walk", 101, np.random.default_rng(1), body=joint_body, fps=50.0)
    _write_amass(tmp_path / "smplx.npz", clip, joint_body, fps_key="mocap_frame_rate")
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
