"""Builders shared by the export tests: a fit result of T frames and observations to go with it."""

from __future__ import annotations

import numpy as np
import torch

T = 12  # frames of the test result


def make_result(body, seed: int = 0):
    """A walk-like ``FitResult`` of T frames with cameras circling the person."""
    from coin_warp.fit.fitter import FitResult
    from coin_warp.geometry.rotations import axis_angle_to_matrix

    rng = np.random.default_rng(seed)
    go = np.stack([np.zeros(T), np.linspace(0, 0.6, T), np.zeros(T)], 1).astype(np.float32)
    pose = (0.2 * rng.standard_normal((T, 23, 3))).astype(np.float32)
    transl = np.stack([np.linspace(0, 1.2, T), np.full(T, 0.95), np.zeros(T)], 1).astype(np.float32)
    betas = (0.5 * rng.standard_normal(10)).astype(np.float32)
    with torch.no_grad():
        joints = body(
            torch.as_tensor(betas)[None],
            torch.as_tensor(go),
            torch.as_tensor(pose),
            torch.as_tensor(transl),
            vertices=False,
        ).joints.numpy()
    cams = np.tile(np.eye(4, dtype=np.float32), (T, 1, 1))
    cams[:, :3, :3] = axis_angle_to_matrix(
        torch.as_tensor(np.stack([np.zeros(T), np.linspace(3.0, 3.4, T), np.zeros(T)], 1))
    ).numpy()
    cams[:, :3, 3] = np.stack([np.linspace(0, 1, T), np.full(T, 1.5), np.full(T, 4.0)], 1)
    return FitResult(go, pose, transl, (rng.random((T, 4)) > 0.5).astype(np.float32), betas, joints, cams, 2.0,
                     np.eye(3, dtype=np.float32), 0.1, {"stage1": [{"total": 1.0}]},
                     {"joints": joints, "cam_to_world": cams, "scale": np.float64(1.9)})  # fmt: skip


def posed(body, result, frames):
    """The body's output (joints, vertices) posed as ``result`` says at ``frames`` (a list or slice)."""
    with torch.no_grad():
        return body(
            torch.as_tensor(result.betas)[None],
            torch.as_tensor(result.global_orient[frames]),
            torch.as_tensor(result.body_pose[frames]),
            torch.as_tensor(result.transl[frames]),
        )


def observation_fields(seed: int = 0, P: int = 40) -> dict:
    """Valid Observations fields of T frames: 640 x 480 images, coco17 keypoints, a scene."""
    from coin_warp.data.observations import visibility_to_csr

    rng = np.random.default_rng(seed)
    cam = np.tile(np.eye(4), (T, 1, 1))
    cam[:, :3, 3] = np.stack([np.linspace(0, 0.5, T), np.zeros(T), np.zeros(T)], 1)
    indptr, indices = visibility_to_csr(rng.random((T, P)) < 0.5)
    return dict(
        fps=25.0, image_size=np.array([640, 480]), intrinsics=np.array([[500.0, 0, 320], [0, 520.0, 240], [0, 0, 1]]),
        valid=np.ones(T, dtype=bool), smpl_global_orient=np.zeros((T, 3)), smpl_body_pose=np.zeros((T, 23, 3)),
        smpl_betas=np.zeros((T, 10)), smpl_transl=np.tile([0.0, 0.0, 4.0], (T, 1)),
        keypoints_2d=rng.uniform(0, 480, size=(T, 17, 2)), keypoints_2d_conf=rng.uniform(0.2, 1.0, (T, 17)),
        keypoints_2d_format="coco17", joints_3d=np.zeros((T, 24, 3)), joints_3d_conf=np.ones((T, 24)),
        slam_cam_to_world=cam, scene_points=rng.normal(size=(P, 3)), scene_visibility_indptr=indptr,
        scene_visibility_indices=indices,
    )  # fmt: skip


def result_from_truth(truth, history: dict, init_offset=(0.0, 0.0, 0.0)):
    """A FitResult that found a synthetic sequence's ground truth exactly.

    Its init is the truth shifted by ``init_offset`` [m]; ``history`` is its loss history.
    """
    from coin_warp.fit.fitter import FitResult

    return FitResult(
        truth.global_orient, truth.body_pose, truth.transl, truth.contacts, truth.betas, truth.joints,
        truth.cam_to_world.astype(np.float32), truth.slam_scale, truth.slam_rotation, truth.slam_height, history,
        {"joints": truth.joints + np.float32(init_offset), "cam_to_world": truth.cam_to_world, "scale": 1.0},
    )  # fmt: skip
