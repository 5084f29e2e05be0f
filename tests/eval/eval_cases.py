"""Constructed motions and camera paths for the metric tests (plain functions: scipy rotations, the rest skeleton)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from coin_warp.body import skeleton


def similarity(points, scale, rotvec, shift):
    """``scale R p + shift`` of (..., 3) points (R from a rotation vector, by scipy)."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    return scale * np.asarray(points) @ R.T + np.asarray(shift)


def walking_body(T: int = 60, seed: int = 0) -> np.ndarray:
    """(T, 24, 3) joints [m]: the rest skeleton, turning slowly while its root follows a curve."""
    rng = np.random.default_rng(seed)
    rest = skeleton.REST_JOINTS - skeleton.REST_JOINTS[0]
    t = np.arange(T) / 30.0
    heading = 0.4 * t + 0.1 * rng.normal()
    root = np.stack([np.sin(0.7 * t) * 2.0, 0.95 + 0.02 * np.sin(6 * t), 1.3 * t], axis=-1)
    R = Rotation.from_rotvec(np.outer(heading, [0.0, 1.0, 0.0])).as_matrix()
    return np.einsum("tij,kj->tki", R, rest) + root[:, None]


def camera_path(T: int = 40, seed: int = 1) -> np.ndarray:
    """(T, 4, 4) camera-to-world matrices on a smooth curve, orientations varying."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    cams = np.tile(np.eye(4), (T, 1, 1))
    cams[:, :3, :3] = Rotation.from_rotvec(np.outer(t, [0.1, 0.5, 0.0]) + 0.05 * rng.normal(size=3)).as_matrix()
    cams[:, :3, 3] = np.stack([3.0 * np.cos(t), 1.5 + 0.3 * t, 3.0 * np.sin(t)], axis=-1)
    return cams
