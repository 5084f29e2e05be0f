"""AMASS motions as ``MotionClip``s: real motion capture for the synthetic world and the prior.

An AMASS ``.npz`` (SMPL-H fits) holds ``poses`` (N, 156) axis-angle (root, 21 body joints,
then 30 finger joints), ``trans`` (N, 3) [m], ``betas`` (16,), ``mocap_framerate`` (SMPL-X
releases: ``mocap_frame_rate``, ``poses`` (N, 165)) and ``gender``. Loading:

* resamples to ``fps`` (30) -- rotations by slerp, translations linearly;
* keeps SMPL's body joints: SMPL-H's root and 21 body joints are SMPL's joints 0-21; SMPL's
  two hand joints (22, 23) have no counterpart and are set to zero rotation;
* turns AMASS's Z-up world into coin-warp's Y-up one (x, y, z) -> (x, z, -y), applied to the
  root about the body's own pelvis so the motion is unchanged;
* puts the feet on the ground (y = 0) and labels contacts as the procedural motions do.

The shape coefficients are SMPL-H's first 10 (approximately SMPL's for official models; for
the built-in stand-in body they have another meaning, so ``betas="zero"`` is available).
"""

from __future__ import annotations

import os

import numpy as np
import torch

from coin_warp.body import skeleton
from coin_warp.data.synth.motions import MotionClip, contact_labels, sole_heights
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from coin_warp.validate import InputError

# (x, y, z) Z-up -> (x, z, -y) Y-up
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_amass_motion(
    path, *, body=None, fps: float = 30.0, max_frames: int | None = None, start_frame: int = 0, betas: str = "file"
) -> MotionClip:
    """Read one AMASS sequence as a MotionClip (kind "amass") in coin-warp's world frame.

    Args:
        path: an AMASS ``.npz``.
        body: the BodyModel to place it with (None: the built-in body).
        fps: output frame rate [1/s].
        max_frames: keep at most this many output frames (after ``start_frame``).
        start_frame: first output frame to keep.
        betas: "file" (the file's first 10) or "zero".
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"AMASS file not found: {path}")
    if betas not in ("file", "zero"):
        raise InputError(f"betas: expected 'file' or 'zero', got {betas!r}")
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in ("poses", "trans") if k not in data.files]
        rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data.files), None)
        if missing or rate_key is None:
            raise InputError(
                f"{path}: missing {missing + ([] if rate_key else ['mocap_framerate'])} (an AMASS .npz has poses, "
                "trans, betas, mocap_framerate)"
            )
        poses = np.asarray(data["poses"], dtype=np.float64)
        trans = np.asarray(data["trans"], dtype=np.float64)
        file_betas = np.asarray(data["betas"], dtype=np.float64).reshape(-1) if "betas" in data.files else np.zeros(10)
        source_fps = float(data[rate_key])
    if poses.ndim != 2 or poses.shape[1] < 66 or len(trans) != len(poses) or trans.shape[1:] != (3,):
        raise InputError(f"{path}: expected poses (N, >= 66) and trans (N, 3), got {poses.shape} and {trans.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()) or not source_fps > 0:
        raise InputError(f"{path}: non-finite poses/trans or a bad frame rate {source_fps}")
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model()

    # SMPL's 24 joints: SMPL-H's first 22, then the two hand joints at rest
    N = len(poses)
    aa = np.zeros((N, skeleton.NUM_JOINTS, 3))
    aa[:, :22] = poses[:, :66].reshape(N, 22, 3)
    rot, trans = _resample(axis_angle_to_matrix(torch.from_numpy(aa)).numpy(), trans, source_fps, fps)
    rot, trans = rot[start_frame:], trans[start_frame:]
    if max_frames is not None:
        rot, trans = rot[:max_frames], trans[:max_frames]
    T = len(rot)
    if T < 2:
        raise InputError(f"{path}: fewer than 2 frames left after resampling to {fps} fps and cropping")

    shape = np.zeros(body.num_betas)
    if betas == "file":
        n = min(len(file_betas), body.num_betas)
        shape[:n] = file_betas[:n]
    dtype, device = body.v_template.dtype, body.v_template.device
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=device)  # noqa: E731
    betas_t = t(shape[None])
    pelvis_rest = (
        body.joints(betas_t, t(np.zeros((1, 3))), t(np.zeros((1, 69))), backend="torch")[0, 0].double().cpu().numpy()
    )
    # rotate the whole body about the world origin: the root turns, and the translation
    # compensates for SMPL rotating the root about its rest pelvis, not the origin
    rot[:, 0] = Z_UP_TO_Y_UP @ rot[:, 0]
    transl = (trans + pelvis_rest) @ Z_UP_TO_Y_UP.T - pelvis_rest
    aa = matrix_to_axis_angle(torch.from_numpy(rot)).numpy()
    go, bp = aa[:, 0], aa[:, 1:]
    joints = (
        body.joints(betas_t.expand(T, -1), t(go), t(bp.reshape(T, -1)), t(transl), backend="torch")
        .double()
        .cpu()
        .numpy()
    )
    soles = sole_heights(body, betas_t)
    lowest = (joints[:, list(skeleton.CONTACT_JOINTS), 1] - soles).min(1)
    # capture floors are not exactly at z = 0: rest the feet on the ground where they are lowest
    drop = np.percentile(lowest, 5)
    transl[:, 1] -= drop
    joints[..., 1] -= drop
    contacts = contact_labels(joints[:, list(skeleton.CONTACT_JOINTS)], soles)
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return MotionClip(
        global_orient=f32(go),
        body_pose=f32(bp),
        transl=f32(transl),
        betas=f32(shape),
        contacts=contacts,
        fps=float(fps),
        kind="amass",
        joints=f32(joints),
        sole_heights=f32(soles),
    )


def _resample(rot: np.ndarray, trans: np.ndarray, source_fps: float, fps: float):
    """(N, J, 3, 3) rotations and (N, 3) translations at ``source_fps`` -> the same at ``fps``."""
    N = len(rot)
    times = np.arange(int(np.floor((N - 1) / source_fps * fps + 1e-9)) + 1) / fps
    x = times * source_fps
    i = np.clip(np.floor(x).astype(int), 0, N - 1)
    j = np.clip(i + 1, 0, N - 1)
    w = x - i
    trans_out = (1 - w)[:, None] * trans[i] + w[:, None] * trans[j]
    # slerp per joint through the relative rotation R_i^T R_j, as axis-angle scaled by w
    rel = np.einsum("tjba,tjbc->tjac", rot[i], rot[j])
    rel_aa = matrix_to_axis_angle(torch.from_numpy(rel)).numpy() * w[:, None, None]
    rot_out = rot[i] @ axis_angle_to_matrix(torch.from_numpy(rel_aa)).numpy()
    return rot_out, trans_out
