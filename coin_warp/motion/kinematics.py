"""Joint positions of a motion on the built-in rest skeleton, for metrics and pictures.

Quality metrics (foot skating, joint speeds, root height) and stick-figure views need
joints, not parameters.  Posing ``skeleton.REST_JOINTS`` (the built-in body's rest joints at
beta = 0) by forward kinematics gives them without any mesh; training data and samples go
through the same function, so their statistics compare like with like.
"""
from __future__ import annotations

import torch

from coin_warp.body import reference, skeleton
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.motion.representation import MotionParams


def joint_positions(motion: MotionParams) -> torch.Tensor:
    """(..., T, 24, 3) world (or canonical) joint positions [m] of ``motion``."""
    lead = motion.transl.shape[:-1]
    axis_angles = torch.cat([motion.global_orient[..., None, :], motion.body_pose], dim=-2)  # (..., T, 24, 3)
    rotations = axis_angle_to_matrix(axis_angles.reshape(-1, skeleton.NUM_JOINTS, 3))
    rest = torch.as_tensor(skeleton.REST_JOINTS, dtype=rotations.dtype, device=rotations.device)
    joints, _ = reference.forward_kinematics(rotations, rest.expand(rotations.shape[0], -1, -1), torch.as_tensor(skeleton.PARENTS))
    return joints.reshape(lead + (skeleton.NUM_JOINTS, 3)) + motion.transl[..., None, :]
