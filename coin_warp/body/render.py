"""A contact sheet of a body model: its rest pose and a few random poses, flat-shaded.

A small painter's-algorithm rasteriser (triangles sorted back to front, filled with OpenCV,
Lambert-shaded per face) with an orthographic camera: no OpenGL, no display, the same
picture on every machine.  Used by ``coin-warp body show`` to eyeball a body model.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import torch

from coin_warp.body import skeleton
from coin_warp.body.model import BodyModel
from coin_warp.validate import InputError

PANEL_SIZE = (360, 420)  # (width, height) [px] of one view
_SKIN = np.array([150, 175, 225], dtype=np.float64)  # BGR
_BACKGROUND = (245, 245, 245)
_KEY_LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])  # towards the light
_FILL_LIGHT = np.array([-0.3, -0.4, 1.0]) / np.linalg.norm([-0.3, -0.4, 1.0])  # lifts the shadows

# Joint-angle ranges [rad] of the random poses: (joint, axis) -> (low, high), on top of a
# small random jitter everywhere, so the poses bend the joints the way people do.
_POSE_RANGES = {
    ("left_hip", 0): (-1.2, 0.3), ("right_hip", 0): (-1.2, 0.3),
    ("left_knee", 0): (0.0, 1.8), ("right_knee", 0): (0.0, 1.8),
    ("left_shoulder", 2): (-1.3, 0.4), ("right_shoulder", 2): (-0.4, 1.3),
    ("left_shoulder", 1): (-0.8, 0.8), ("right_shoulder", 1): (-0.8, 0.8),
    ("left_elbow", 1): (-2.0, 0.0), ("right_elbow", 1): (0.0, 2.0),
    ("spine1", 0): (-0.2, 0.5), ("neck", 1): (-0.5, 0.5),
}  # fmt: skip


def random_body_poses(num_poses: int, seed: int = 0) -> np.ndarray:
    """(num_poses, 23, 3) plausible random axis-angle body poses [rad], reproducible by seed."""
    rng = np.random.default_rng(seed)
    pose = rng.normal(0.0, 0.08, size=(num_poses, skeleton.NUM_BODY_JOINTS, 3))
    for (name, axis), (lo, hi) in _POSE_RANGES.items():
        pose[:, skeleton.JOINT_NAMES.index(name) - 1, axis] = rng.uniform(lo, hi, size=num_poses)
    return pose


def rasterise(vertices: np.ndarray, faces: np.ndarray, size: tuple[int, int], *, side: bool = False) -> np.ndarray:
    """Flat-shaded orthographic view of one mesh, (H, W, 3) uint8 BGR.

    Args:
        vertices: (V, 3) positions [m], Y up.
        faces: (F, 3) triangles wound counter-clockwise seen from outside.
        size: (width, height) of the image [px].
        side: False for the front view (looking along -z), True for the right side view
            (looking along +x, the face to the image's right).
    """
    width, height = size
    v = vertices[:, [2, 1, 0]] * np.array([1.0, 1.0, -1.0]) if side else vertices
    image = np.full((height, width, 3), _BACKGROUND, dtype=np.uint8)
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = 0.9 * min(width / max(hi[0] - lo[0], 1e-6), height / max(hi[1] - lo[1], 1e-6))
    centre = 0.5 * (lo + hi)
    px = np.empty((len(v), 2))
    px[:, 0] = width / 2 + scale * (v[:, 0] - centre[0])
    px[:, 1] = height / 2 - scale * (v[:, 1] - centre[1])
    tri = v[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    visible = normal[:, 2] > 0.0  # facing the camera (which looks along -z from +z)
    shade = 0.3 + 0.55 * np.clip(normal @ _KEY_LIGHT, 0.0, 1.0) + 0.25 * np.clip(normal @ _FILL_LIGHT, 0.0, 1.0)
    shade = np.minimum(shade, 1.0)
    depth = tri[:, :, 2].mean(axis=1)
    pts = np.round(px[faces] * 16).astype(np.int32)  # 4 fractional bits for cv2
    for f in np.flatnonzero(visible)[np.argsort(depth[visible], kind="stable")]:  # back to front
        colour = tuple(int(c) for c in _SKIN * shade[f])
        cv2.fillConvexPoly(image, pts[f], colour, lineType=cv2.LINE_AA, shift=4)
    return image


def _label(image: np.ndarray, text: str) -> np.ndarray:
    cv2.putText(image, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (40, 40, 40), 1, cv2.LINE_AA)
    return image


def render_body_sheet(
    model: BodyModel, out_path: str | os.PathLike, *, num_random_poses: int = 4, seed: int = 0
) -> np.ndarray:
    """Write a PNG of ``model``: rest pose (front and right side) and random poses (front).

    Args:
        model: the body to show (mean shape, betas = 0).
        out_path: where the PNG goes (folders are created).
        num_random_poses: how many random poses after the rest pose (0..16).
        seed: seed of the random poses.

    Returns:
        The (H, W, 3) uint8 BGR image that was written.
    """
    if not isinstance(num_random_poses, int) or not 0 <= num_random_poses <= 16:
        raise InputError(f"num_random_poses: expected an integer in [0, 16], got {num_random_poses!r}")
    poses = np.concatenate([np.zeros((1, skeleton.NUM_BODY_JOINTS, 3)), random_body_poses(num_random_poses, seed)])
    like = dict(dtype=model.v_template.dtype, device=model.v_template.device)
    N = len(poses)
    with torch.no_grad():
        out = model(
            torch.zeros(1, model.num_betas, **like),
            torch.zeros(N, 3, **like),
            torch.as_tensor(poses.reshape(N, -1), **like),
            backend="torch",
        )
    verts = out.vertices.double().cpu().numpy()
    faces = model.faces.cpu().numpy()
    panels = [
        _label(rasterise(verts[0], faces, PANEL_SIZE), "rest (front)"),
        _label(rasterise(verts[0], faces, PANEL_SIZE, side=True), "rest (right side)"),
    ]
    panels += [_label(rasterise(verts[i], faces, PANEL_SIZE), f"random pose {i}") for i in range(1, N)]
    columns = min(len(panels), 3)
    rows = -(-len(panels) // columns)
    blank = np.full_like(panels[0], _BACKGROUND)
    panels += [blank] * (rows * columns - len(panels))
    sheet = np.vstack([np.hstack(panels[r * columns : (r + 1) * columns]) for r in range(rows)])
    out_path = os.fspath(out_path)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    if not cv2.imwrite(out_path, sheet):
        raise InputError(f"out_path: could not write a PNG to {out_path!r}")
    return sheet
