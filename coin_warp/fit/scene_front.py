"""The other side of L_HSR: scene points SLAM saw on the person lie in front of it.

L_HSR (Sec. 3.3) bounds the scale from below: a point hidden behind the person must be deeper
than its nearest joint, and point depths grow with s. Its mirror bounds s from above: a point
that SLAM *saw* in a frame where it projects onto the person's body (not just its box) was not
hidden by the person, so it lies in front of it (the ground before the feet, seen past the
legs; an object between camera and person):

    L_front = (1/|P|) sum_{(i, p) seen on the body} max(0, z_ip - z_{i, j_i(p)})

with z_ip = s r3_i . (p - c_i) the point's depth in camera i and j_i(p) the joint nearest to its
projection (as in L_HSR). This is not in the paper, whose one-sided loss leans on the image
terms to hold s (docs/fit.md); it is off by default (weight 0, term name "hsr_front").

The body's image region is fixed once from the camera-space estimate: a pixel is on the body
when it is within the projected limb radius of a projected bone (SMPL's tree, parent to child).
Point projections do not depend on s, so the (frame, point) pairs are chosen once; each step
only compares their depths with the current joints' (a gather over a few hundred pairs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from coin_warp.body.skeleton import PARENTS

# Half the thickness of a limb [m]: a point within this distance of a bone, seen from the
# camera, projects onto the body. Thin limbs make the region conservative (too few pairs
# rather than background points taken for the body).
LIMB_RADIUS = 0.05


@dataclass
class FrontPairs:
    """(frame, point) pairs seen on the body: frames (N,), points (N,) int64, on one device."""

    frames: torch.Tensor
    points: torch.Tensor

    def __len__(self) -> int:
        return int(self.frames.numel())


def seen_on_body(obs, joints_cam: np.ndarray, *, radius: float = LIMB_RADIUS, device="cpu") -> FrontPairs:
    """The pairs of ``obs`` whose seen scene point projects within ``radius`` of a bone.

    Args:
        obs: the Observations (scene points, per-frame visibility, SLAM cameras, intrinsics).
        joints_cam: (T, 24, 3) the camera-space estimate's joints [m] (the lifted init's).
    """
    if not obs.has_scene or len(obs.scene_points) == 0:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return FrontPairs(empty, empty)
    valid = np.asarray(obs.valid, dtype=bool)
    K = np.asarray(obs.intrinsics, dtype=np.float64)
    K = np.broadcast_to(K, (obs.num_frames, 3, 3)) if K.ndim == 2 else K
    points = np.asarray(obs.scene_points, dtype=np.float64)
    indptr, indices = obs.scene_visibility_indptr, obs.scene_visibility_indices
    frames, chosen = [], []
    child = np.arange(1, len(PARENTS))
    for t in np.flatnonzero(valid):
        seen = np.asarray(indices[indptr[t] : indptr[t + 1]], dtype=np.int64)
        joints = joints_cam[t]
        if len(seen) == 0 or (joints[:, 2] <= 0.05).any():
            continue
        R, c = obs.slam_cam_to_world[t, :3, :3], obs.slam_cam_to_world[t, :3, 3]
        q = (points[seen] - c) @ R  # SLAM-unit camera coordinates: the projection needs no scale
        front = q[:, 2] > 1e-6
        seen, q = seen[front], q[front]
        uv = q[:, :2] / q[:, 2:3] * K[t, [0, 1], [0, 1]] + K[t, :2, 2]
        joints_uv = joints[:, :2] / joints[:, 2:3] * K[t, [0, 1], [0, 1]] + K[t, :2, 2]
        a, b = joints_uv[PARENTS[child]], joints_uv[child]  # (23, 2) bone ends
        depth = 0.5 * (joints[PARENTS[child], 2] + joints[child, 2])
        radius_px = radius * K[t, 0, 0] / depth  # (23,)
        ab = b - a
        along = np.clip(((uv[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0.0, 1.0)
        gap = np.linalg.norm(uv[:, None] - (a + along[..., None] * ab), axis=-1)  # (n, 23) [px]
        on_body = (gap < radius_px).any(1)
        frames.append(np.full(int(on_body.sum()), t))
        chosen.append(seen[on_body])
    if not frames:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return FrontPairs(empty, empty)
    as_t = lambda x: torch.as_tensor(np.concatenate(x), dtype=torch.int64, device=device)  # noqa: E731
    return FrontPairs(as_t(frames), as_t(chosen))


def front_loss(
    pairs: FrontPairs,
    points: torch.Tensor,
    R_slam: torch.Tensor,
    c_slam: torch.Tensor,
    scale: torch.Tensor,
    joints_cam: torch.Tensor,
    K: torch.Tensor,
    num_points: int,
) -> torch.Tensor:
    """L_front of the current cameras, scale and camera-space joints (differentiable in all).

    Args:
        points: (P, 3) scene points [SLAM units]; R_slam, c_slam: (T, 3, 3), (T, 3) the corrected
            SLAM cameras; scale: () s; joints_cam: (T, 24, 3) [m]; K: (3, 3) or (T, 3, 3).
    """
    if len(pairs) == 0:
        return scale * 0.0
    t, p = pairs.frames, pairs.points
    q = torch.einsum("nji,nj->ni", R_slam[t], points[p] - c_slam[t])  # (N, 3) SLAM-unit camera coordinates
    Kt = K[t] if K.dim() == 3 else K.expand(len(pairs), 3, 3)
    f, centre = torch.stack([Kt[:, 0, 0], Kt[:, 1, 1]], -1), Kt[:, :2, 2]
    uv = q[:, :2] / q[:, 2:3] * f + centre
    joints = joints_cam[t]  # (N, 24, 3)
    z = joints[..., 2].clamp_min(0.05)
    joints_uv = joints[..., :2] / z[..., None] * f[:, None] + centre[:, None]
    nearest = (joints_uv - uv[:, None]).square().sum(-1).argmin(-1)  # (N,)
    z_joint = joints[torch.arange(len(pairs), device=joints.device), nearest, 2]
    return torch.relu(scale * q[:, 2] - z_joint).sum() / num_points


__all__ = ["LIMB_RADIUS", "FrontPairs", "front_loss", "seen_on_body"]
