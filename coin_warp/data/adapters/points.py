"""SLAM point clouds from PLY files, and per-frame visibility from projecting them."""
from __future__ import annotations

import os

import numpy as np

from coin_warp.data.synth.cameras import project, to_camera
from coin_warp.validate import InputError


def read_ply_points(path) -> np.ndarray:
    """(P, 3) float64 vertex positions of a PLY point cloud or mesh (read with trimesh; faces ignored)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"point cloud file not found: {path}")
    import trimesh

    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as err:  # trimesh raises many types for bad files
        raise InputError(f"{path}: not a readable PLY file ({err})") from None
    points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InputError(f"{path}: expected vertices (P, 3) with P >= 1, got {points.shape}")
    if not np.isfinite(points).all():
        raise InputError(f"{path}: vertex positions hold NaN or inf")
    return points


def visibility_by_projection(
    points: np.ndarray, cam_to_world: np.ndarray, intrinsics: np.ndarray, image_size, *, max_per_frame: int | None = 2000, seed: int = 0
) -> np.ndarray:
    """(T, P) bool: points in front of each camera and inside its image (a SLAM map's visibility
    when the tool did not save it). Capped at ``max_per_frame`` random points per frame.

    Args:
        points: (P, 3) in the trajectory's frame; cam_to_world: (T, 4, 4); intrinsics: (3, 3) [px].
    """
    W, H = image_size
    rng = np.random.default_rng(seed)
    visible = np.zeros((cam_to_world.shape[0], points.shape[0]), dtype=bool)
    for t in range(cam_to_world.shape[0]):
        cam = to_camera(points[None], cam_to_world[t : t + 1])[0]
        uv = project(cam, intrinsics)
        idx = np.nonzero((cam[:, 2] > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))[0]
        if max_per_frame is not None and len(idx) > max_per_frame:
            idx = rng.choice(idx, max_per_frame, replace=False)
        visible[t, idx] = True
    return visible
