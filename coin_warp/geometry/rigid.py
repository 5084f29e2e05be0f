"""Rigid transforms between world, SLAM and camera frames (torch; the 4x4 helpers in numpy).

Trajectories are stored camera-to-world (R_c2w, t_c2w: the camera's orientation and centre);
projection needs world-to-camera (R_w2c = R_c2w^T, t_w2c = -R_c2w^T t_c2w). Rotations act on
column vectors; arrays are frames-first.
"""

from __future__ import annotations

import numpy as np
import torch

from coin_warp.validate import InputError


def invert_rigid(R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of x -> R x + t: returns (R^T, -R^T t).

    Args:
        R: (..., 3, 3) rotations.
        t: (..., 3) translations.
    """
    if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,) or R.shape[:-2] != t.shape[:-1]:
        raise InputError(f"R, t: expected shapes (..., 3, 3) and (..., 3), got {tuple(R.shape)} and {tuple(t.shape)}")
    Rt = R.transpose(-1, -2)
    return Rt, -(Rt @ t.unsqueeze(-1)).squeeze(-1)


def transform_points(R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """R x + t for (..., K, 3) points with per-frame (..., 3, 3) R and (..., 3) t."""
    return torch.einsum("...ij,...kj->...ki", R, points) + t.unsqueeze(-2)


def scaled_camera(
    R_c2w: torch.Tensor, t_c2w: torch.Tensor, scale: torch.Tensor | float
) -> tuple[torch.Tensor, torch.Tensor]:
    """World-to-camera (R_w2c, t_w2c) of a SLAM camera-to-world trajectory scaled by ``scale``.

    The scaled camera sits at ``scale * t_c2w``; the result is in the SLAM frame's orientation
    and metric units (apply the world-from-SLAM R0, h0 separately).
    """
    return invert_rigid(R_c2w, scale * t_c2w)


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations and (..., 3) translations -> (..., 4, 4) transforms (numpy)."""
    M = np.tile(np.eye(4), R.shape[:-2] + (1, 1))
    M[..., :3, :3] = R
    M[..., :3, 3] = t
    return M


def invert_rigid_matrix(M: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms (numpy): ``invert_rigid`` on the packed form."""
    R = np.swapaxes(M[..., :3, :3], -1, -2)
    return rigid(R, -np.einsum("...ij,...j->...i", R, M[..., :3, 3]))
