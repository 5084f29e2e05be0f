"""Pack SMPL motion parameters into the prior's features and unpack them, exactly.

The denoiser knows tensors, not SMPL: this module is the only translator.  Rotations go
axis-angle -> matrix -> 6D (the first two columns); back, 6D -> matrix by Gram-Schmidt ->
axis-angle, which is the exact inverse on valid 6D vectors (and a projection onto the
nearest rotation for the network's unconstrained outputs).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coin_warp.body.skeleton import CONTACT_JOINTS, NUM_BODY_JOINTS
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
from coin_warp.motion import layout
from coin_warp.validate import check_tensor


@dataclass
class MotionParams:
    """SMPL motion of one or more sequences, frames-first (leading batch dims allowed).

    global_orient: (..., T, 3) root axis-angle [rad]
    body_pose: (..., T, 23, 3) body joints' axis-angle [rad]
    transl: (..., T, 3) root translation [m]
    contacts: (..., T, 4) foot contacts of joints 7, 8, 10, 11 (0..1; the prior's outputs are
        continuous, threshold at 0.5 for labels)
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    transl: torch.Tensor
    contacts: torch.Tensor


def pack_motion(motion: MotionParams, *, finite: bool = True) -> torch.Tensor:
    """MotionParams -> (..., T, FEATURE_DIM) features (see coin_warp.motion.layout).

    ``finite=False`` skips the NaN/inf scans (each a device sync on CUDA) and keeps the shape
    checks: for a fitting step's own motion, whose losses are checked for finiteness anyway.
    """
    go = check_tensor(
        "global_orient", motion.global_orient, (None,) * (motion.global_orient.ndim - 1) + (3,), finite=finite
    )
    lead = tuple(go.shape[:-1])
    check_tensor("body_pose", motion.body_pose, lead + (NUM_BODY_JOINTS, 3), finite=finite)
    check_tensor("transl", motion.transl, lead + (3,), finite=finite)
    check_tensor("contacts", motion.contacts, lead + (len(CONTACT_JOINTS),), finite=finite)
    return pack_motion_unchecked(motion)


def pack_motion_unchecked(motion: MotionParams) -> torch.Tensor:
    """``pack_motion`` without the input checks (each a device sync on CUDA).

    For data validated once up front (coin_warp.motion.windows.FrameBank).
    """
    root6d = matrix_to_rot6d(axis_angle_to_matrix(motion.global_orient))
    body6d = matrix_to_rot6d(axis_angle_to_matrix(motion.body_pose)).flatten(-2)
    return torch.cat([motion.transl, root6d, body6d, motion.contacts.to(root6d.dtype)], dim=-1)


def unpack_motion(features: torch.Tensor, *, finite: bool = True) -> MotionParams:
    """(..., T, FEATURE_DIM) features -> MotionParams (the exact inverse of pack_motion; ``finite`` as there)."""
    check_tensor("features", features, (None,) * (features.ndim - 1) + (layout.FEATURE_DIM,), finite=finite)
    root_R = rot6d_to_matrix(features[..., layout.ROOT_ORIENT])
    body6d = features[..., layout.BODY_POSE].unflatten(-1, (NUM_BODY_JOINTS, 6))
    return MotionParams(
        global_orient=matrix_to_axis_angle(root_R),
        body_pose=matrix_to_axis_angle(rot6d_to_matrix(body6d)),
        transl=features[..., layout.TRANSL],
        contacts=features[..., layout.CONTACTS],
    )
