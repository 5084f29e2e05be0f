import math
import types

import numpy as np
import pytest
import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from coin_warp.motion import FEATURE_DIM, FrameBank, canonicalise, corpus_windows, layout, uncanonicalise
from coin_warp.motion.canonical import heading, mean_heading, yaw_matrix
from coin_warp.validate import InputError


def world_root(batch=4, frames=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    go = torch.randn(batch, frames, 3, generator=g, dtype=torch.float64) * 0.8
    transl = torch.randn(batch, frames, 3, generator=g, dtype=torch.float64)
    transl[..., 1] = transl[..., 1].abs() + 0.2
    return go, transl


def test_canonical_frame_facts():
    go, transl = world_root()
    go_c, transl_c, frame = canonicalise(go, transl)
    # first frame at the origin in the ground plane, heights unchanged
    assert torch.allclose(transl_c[:, 0, [0, 2]], torch.zeros(4, 2, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(transl_c[..., 1], transl[..., 1], atol=1e-12)
    # first frame faces +z
    assert torch.allclose(heading(axis_angle_to_matrix(go_c[:, 0])), torch.zeros(4, dtype=torch.float64), atol=1e-9)
    # a rigid motion: distances between frames and relative rotations are kept
    assert torch.allclose(torch.cdist(transl_c, transl_c), torch.cdist(transl, transl), atol=1e-10)
    R, R_c = axis_angle_to_matrix(go), axis_angle_to_matrix(go_c)
    rel = R[:, :1].transpose(-1, -2) @ R
    assert torch.allclose(R_c[:, :1].transpose(-1, -2) @ R_c, rel, atol=1e-9)


def test_uncanonicalise_inverts():
    go, transl = world_root(seed=1)
    go_c, transl_c, frame = canonicalise(go, transl)
    go_back, transl_back = uncanonicalise(go_c, transl_c, frame)
    assert torch.allclose(transl_back, transl, atol=1e-10)
    assert torch.allclose(axis_angle_to_matrix(go_back), axis_angle_to_matrix(go), atol=1e-10)


def test_heading_of_pure_yaw_and_of_a_body_lying_face_up():
    yaw = torch.tensor([0.0, 0.5, -2.0, 3.0], dtype=torch.float64)
    assert torch.allclose(heading(yaw_matrix(yaw)), yaw, atol=1e-12)
    # forward axis straight up (lying on the back): heading read from the left axis
    lie = axis_angle_to_matrix(torch.tensor([-math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    turned = yaw_matrix(torch.tensor(0.7, dtype=torch.float64)) @ lie
    assert heading(turned).item() == pytest.approx(0.7, abs=1e-9)


def test_windows_are_canonical_and_skip_short_clips():
    rng = np.random.default_rng(0)

    def clip(T, fps=30.0):
        return types.SimpleNamespace(
            global_orient=rng.normal(size=(T, 3)) * 0.5,
            body_pose=rng.normal(size=(T, 23, 3)) * 0.2,
            transl=rng.normal(size=(T, 3)),
            contacts=(rng.random((T, 4)) > 0.5).astype(np.float32),
            fps=fps,
        )

    clips = [clip(50), clip(10), clip(120, fps=60.0)]  # the 60 fps clip resamples to 60 frames
    bank = FrameBank(clips, length=20)
    assert bank.num_clips == 2 and bank.num_frames == 110
    assert len(bank.starts) == (50 - 19) + (60 - 19)
    w = corpus_windows(clips, length=20, stride=10)
    assert w.shape == (4 + 5, 20, FEATURE_DIM)
    assert torch.allclose(w[:, 0, layout.TRANSL][:, [0, 2]], torch.zeros(9, 2), atol=1e-6)
    with pytest.raises(InputError, match="at least one clip"):
        FrameBank([clip(10)], length=20)
    bad = clip(30)
    bad.body_pose = bad.body_pose[:, :22]
    with pytest.raises(InputError, match=r"clips\[0\].body_pose"):
        FrameBank([bad], length=20)


def test_mean_heading_frame_faces_the_window_not_its_first_frame():
    # a walk whose first frame is turned 0.4 rad off the heading every other frame keeps
    frames = 12
    yaw = torch.full((2, frames), 1.0, dtype=torch.float64)
    yaw[:, 0] = 1.4
    go = matrix_to_axis_angle(yaw_matrix(yaw))
    transl = torch.randn(2, frames, 3, dtype=torch.float64)
    go_c, transl_c, frame = canonicalise(go, transl, heading_from="mean")
    yaw_c = heading(axis_angle_to_matrix(go_c))
    expected_mean = math.atan2(math.sin(1.4) + 11 * math.sin(1.0), math.cos(1.4) + 11 * math.cos(1.0))
    assert torch.allclose(frame.yaw, torch.full((2,), expected_mean, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(yaw_c.mean(-1), torch.zeros(2, dtype=torch.float64), atol=0.01)
    assert yaw_c[0, 0].item() == pytest.approx(1.4 - expected_mean, abs=1e-9)  # the first frame is not pinned
    # still a rigid motion with the first frame's ground point at the origin, and invertible
    assert torch.allclose(transl_c[:, 0, [0, 2]], torch.zeros(2, 2, dtype=torch.float64), atol=1e-12)
    go_back, transl_back = uncanonicalise(go_c, transl_c, frame)
    assert torch.allclose(transl_back, transl, atol=1e-10)
    assert torch.allclose(axis_angle_to_matrix(go_back), axis_angle_to_matrix(go), atol=1e-10)
    # the first frame's heading decides the default frame
    _, _, first = canonicalise(go, transl)
    assert torch.allclose(first.yaw, torch.full((2,), 1.4, dtype=torch.float64), atol=1e-9)


def test_mean_heading_of_a_full_turn_falls_back_to_the_first_frame():
    yaw = torch.linspace(0.3, 0.3 + 2 * math.pi, 41, dtype=torch.float64)[:-1]  # headings all round
    assert mean_heading(yaw).item() == pytest.approx(0.3, abs=1e-9)
    with pytest.raises(InputError, match="heading_from"):
        canonicalise(*world_root(), heading_from="last")
