"""Assemble one ``Observations`` bundle from the adapters' pieces, aligned on video frames."""

from __future__ import annotations

import warnings

import numpy as np
import torch

from coin_warp.data.adapters.keypoints_json import MAX_FRAMES, KeypointTrack
from coin_warp.data.adapters.points import visibility_by_projection
from coin_warp.data.adapters.smpl_outputs import SmplTrack
from coin_warp.data.adapters.trajectory import CameraPoses, poses_for_frames, rebase_to_first_camera
from coin_warp.data.adapters.visibility import estimate_visibility
from coin_warp.data.observations import MIN_ROOT_DEPTH_M, Observations, visibility_to_csr
from coin_warp.validate import InputError


def assemble_observations(
    smpl: SmplTrack,
    keypoints: KeypointTrack,
    trajectory: CameraPoses,
    *,
    body,
    intrinsics: np.ndarray,
    image_size,
    fps: float = 30.0,
    num_frames: int | None = None,
    time_unit: str = "index",
    points: np.ndarray | None = None,
    visibility: np.ndarray | None = None,
    observed: tuple[np.ndarray, np.ndarray] | None = None,
    visibility_mode: str = "occlusion",
    person_region: str = "box",
    video_path: str | None = None,
    max_points_per_frame: int = 2000,
    max_frames: int = MAX_FRAMES,
) -> Observations:
    """One bundle of T frames (frame t = video frame t).

    Args:
        smpl: per-frame camera-space SMPL (WHAM/HybrIK reader); frames it lacks are filled
            from the nearest frame it has and marked invalid.
        keypoints: COCO-17 2D keypoints per frame (frames without a detection: invalid).
        trajectory: the SLAM camera-to-world poses, any frame and scale; re-expressed in
            the first frame's camera (coin-warp's SLAM frame) together with ``points``.
        body: the BodyModel that turns the SMPL parameters into the root-relative 3D joints.
        intrinsics: (3, 3) K [px]; image_size: (width, height) [px].
        num_frames: T (default: every frame the SMPL and keypoints cover).
        time_unit: how the trajectory's timestamps count ("index" frames or "seconds").
        points: (P, 3) SLAM point cloud in the trajectory's frame, or None.
        visibility: (T, P) bool per-frame visibility, used as given.
        observed: (seen (T, P) bool, covered (T,) bool) from ``read_observed_points``: the
            SLAM tool's own per-frame observations (preferred); frames it does not cover
            are estimated as ``visibility_mode`` says.
        visibility_mode: how visibility is estimated from the cloud alone: "occlusion"
            (``estimate_visibility``: depth-ordered splatting, and nothing on the person's
            box is seen: the person's detector box, else the SMPL estimate's projected
            joints' box) or "projection" (every point in view is seen: L_HSR then has
            almost nothing to work with; kept to compare).
        max_frames: refuse a bundle of more frames than this (before allocating it).
    """
    if visibility_mode not in ("occlusion", "projection"):
        raise InputError(f"visibility_mode: expected 'occlusion' or 'projection', got {visibility_mode!r}")
    T = int(num_frames) if num_frames is not None else int(max(smpl.frames.max() + 1, len(keypoints.conf)))
    if T > max_frames:
        raise InputError(
            f"num_frames: {T} frames (SMPL frame ids up to {int(smpl.frames.max())}) is more than max_frames = "
            f"{max_frames} "
            f"(--max-frames)"
        )
    if T < 1:
        raise InputError(f"num_frames: expected at least 1 frame, got {T}")
    have = np.zeros(T, dtype=bool)
    inside = (smpl.frames >= 0) & (smpl.frames < T)
    have[smpl.frames[inside]] = True
    if not have.any():
        raise InputError(f"smpl: no frames in 0..{T - 1} (file frames {smpl.frames.min()}..{smpl.frames.max()})")
    # row of the SMPL track for every frame: its own, else the nearest one it has
    rows = np.full(T, -1)
    rows[smpl.frames[inside]] = np.nonzero(inside)[0]
    known, frames = np.nonzero(have)[0], np.arange(T)
    after = np.searchsorted(known, frames)
    right = known[np.clip(after, 0, len(known) - 1)]
    left = known[np.clip(after - 1, 0, len(known) - 1)]
    rows = rows[np.where(np.abs(left - frames) <= np.abs(right - frames), left, right)]
    go, bp, betas = smpl.global_orient[rows], smpl.body_pose[rows], smpl.betas[rows]

    dtype, device = body.v_template.dtype, body.v_template.device
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=device)  # noqa: E731
    joints = body.joints(t(betas), t(go), t(bp.reshape(T, -1)), backend="torch").detach().double().cpu().numpy()
    if smpl.transl is not None:
        transl = smpl.transl[rows]
    else:
        rest_pelvis = body.joints(t(betas), t(np.zeros((T, 3))), t(np.zeros((T, 69))), backend="torch")[:, 0]
        transl = smpl.pelvis[rows] - rest_pelvis.detach().double().cpu().numpy()
    joints_3d = joints - joints[:, :1]
    joints_conf = np.ones((T, 24)) if smpl.joint_conf is None else smpl.joint_conf[rows]

    kp = np.zeros((T, 17, 2))
    kp_conf = np.zeros((T, 17))
    boxes = np.zeros((T, 4))
    n = min(T, len(keypoints.conf))
    kp[:n], kp_conf[:n], boxes[:n] = keypoints.keypoints[:n], keypoints.conf[:n], keypoints.boxes[:n]
    detected = np.zeros(T, dtype=bool)
    detected[:n] = keypoints.detected[:n]
    if smpl.boxes is not None:
        boxes = np.where(detected[:, None], boxes, smpl.boxes[rows])
    valid = have & detected
    # the root's camera depth (pelvis = rest pelvis + transl), and the translation's own z that the bundle checks
    near = np.minimum(transl[:, 2] + joints[:, 0, 2], transl[:, 2])
    inside_camera = valid & (near < MIN_ROOT_DEPTH_M)
    if inside_camera.any():
        warnings.warn(
            f"smpl: {int(inside_camera.sum())} frames put the person's root within {MIN_ROOT_DEPTH_M} m of the camera "
            f"centre (first: frame {int(np.argmax(inside_camera))}, depth {near[inside_camera][0]:.3g} m); marked "
            "invalid",
            stacklevel=2,
        )
        valid &= ~inside_camera
    joints_conf = np.where(have[:, None], joints_conf, 0.0)
    if not valid.any():
        warnings.warn(
            "assemble_observations: no frame has both an SMPL estimate and a keypoint detection", stacklevel=2
        )

    cams, measured = poses_for_frames(trajectory, T, fps=fps, time_unit=time_unit)
    if not measured.all():
        warnings.warn(
            f"trajectory: {int((~measured).sum())} of {T} frames had no pose and were interpolated", stacklevel=2
        )
    slam, to_first = rebase_to_first_camera(cams)
    fields = {}
    if points is not None:
        points_first = points @ to_first[:3, :3].T + to_first[:3, 3]
        if visibility is None:
            if visibility_mode == "projection":
                visibility = visibility_by_projection(
                    points_first, slam, intrinsics, image_size, max_per_frame=max_points_per_frame
                )
            else:
                person = np.where((detected | (smpl.boxes is not None))[:, None], _ordered(boxes), [1.0, 1.0, 0.0, 0.0])
                visibility = estimate_visibility(
                    points_first,
                    slam,
                    intrinsics,
                    image_size,
                    person_boxes=person,
                    joints_cam=joints + transl[:, None],
                    region=person_region,
                    max_per_frame=max_points_per_frame,
                )
            if observed is not None:
                seen, covered = observed
                if seen.shape != visibility.shape or covered.shape != (T,):
                    raise InputError(
                        f"observed: expected ({T}, {len(points)}) seen and ({T},) covered, got {seen.shape}, "
                        f"{covered.shape}"
                    )
                visibility = np.where(covered[:, None], seen, visibility)
        indptr, indices = visibility_to_csr(visibility)
        fields = dict(scene_points=points_first, scene_visibility_indptr=indptr, scene_visibility_indices=indices)
    return Observations(
        fps=fps,
        image_size=np.asarray(image_size),
        intrinsics=intrinsics,
        valid=valid,
        smpl_global_orient=go,
        smpl_body_pose=bp,
        smpl_betas=betas,
        smpl_transl=transl,
        keypoints_2d=kp,
        keypoints_2d_conf=kp_conf,
        keypoints_2d_format="coco17",
        joints_3d=joints_3d,
        joints_3d_conf=joints_conf,
        slam_cam_to_world=slam,
        boxes=_ordered(boxes),
        video_path=video_path,
        **fields,
    )


def _ordered(boxes: np.ndarray) -> np.ndarray:
    """Boxes with x0 <= x1 and y0 <= y1 (detectors occasionally emit degenerate ones)."""
    return np.concatenate([np.minimum(boxes[:, :2], boxes[:, 2:]), np.maximum(boxes[:, :2], boxes[:, 2:])], 1)
