"""Joint positions of a motion on the built-in rest skeleton, for metrics and pictures.

Quality metrics (foot skating, joint speeds, root height) and stick-figure views need
joints, not parameters.  Posing ``skeleton.REST_JOINTS`` (the built-in body's rest joints at
beta = 0) by forward kinematics gives them without any mesh; training data and samples go
through the same function, so their statistics compare like with like.
"""

from __future__ import annotations

import torch

from coin_warp.body import reference, skeleton
from coin_warp.geometry.rotations import axis_angle_to_matrix, rot6d_to_matrix
from coin_warp.motion import layout
from coin_warp.motion.representation import MotionParams


def joint_positions(motion: MotionParams) -> torch.Tensor:
    """(..., T, 24, 3) world (or canonical) joint positions [m] of ``motion``."""
    lead = motion.transl.shape[:-1]
    axis_angles = torch.cat([motion.global_orient[..., None, :], motion.body_pose], dim=-2)  # (..., T, 24, 3)
    rotations = axis_angle_to_matrix(axis_angles.reshape(-1, skeleton.NUM_JOINTS, 3))
    rest = torch.as_tensor(skeleton.REST_JOINTS, dtype=rotations.dtype, device=rotations.device)
    joints, _ = reference.forward_kinematics(
        rotations, rest.expand(rotations.shape[0], -1, -1), torch.as_tensor(skeleton.PARENTS)
    )
    return joints.reshape(lead + (skeleton.NUM_JOINTS, 3)) + motion.transl[..., None, :]


def feature_joint_positions(features: torch.Tensor, joints=skeleton.CONTACT_JOINTS) -> torch.Tensor:
    """Positions of a few ``joints`` straight from (denormalised) prior features.

    The same as ``joint_positions`` gives them, posing only those joints' ancestors.

    The prior's training loss on foot contacts needs the feet of every predicted window at
    every step: the chain pelvis-hip-knee-ankle-foot is 5 of the 24 joints, and the 6D
    rotations are turned into matrices directly (no axis-angle round trip).

    Args:
        features: (..., T, FEATURE_DIM) denormalised features (coin_warp.motion.layout);
            unconstrained 6D values (a network's output) are projected onto rotations.
        joints: SMPL joint indices wanted.

    Returns:
        (..., T, len(joints), 3) positions [m], differentiable in ``features``.
    """
    parents = skeleton.PARENTS
    needed: set[int] = set()
    for j in joints:
        while j >= 0 and j not in needed:
            needed.add(int(j))
            j = int(parents[j])
    rest = torch.as_tensor(skeleton.REST_JOINTS, dtype=features.dtype, device=features.device)
    world_rot: dict[int, torch.Tensor] = {}
    position: dict[int, torch.Tensor] = {}
    for j in sorted(needed):  # parents have smaller indices than their children
        R = rot6d_to_matrix(features[..., layout.joint_slice(j)])
        if j == 0:
            world_rot[0], position[0] = R, rest[0] + features[..., layout.TRANSL]
            continue
        p = int(parents[j])
        position[j] = position[p] + (world_rot[p] @ (rest[j] - rest[p]))
        world_rot[j] = world_rot[p] @ R
    return torch.stack([position[int(j)] for j in joints], dim=-2)
