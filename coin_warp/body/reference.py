"""Plain-torch SMPL math: the reference every Warp body kernel is checked against.

Same equations as smplx's ``lbs`` (Loper et al. 2015), written for clarity, not speed.
Shapes: N frames, V vertices, J joints, B shape coefficients.
"""

from __future__ import annotations

import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix


def shape_blend(betas: torch.Tensor, shapedirs: torch.Tensor) -> torch.Tensor:
    """(N, B) betas, (V, 3, B) directions -> (N, V, 3) offsets [m]."""
    return torch.einsum("nb,vkb->nvk", betas, shapedirs)


def pose_features(rotations: torch.Tensor) -> torch.Tensor:
    """(N, J, 3, 3) local rotations -> (N, 9 (J-1)) pose-corrective features vec(R_j - I), j >= 1."""
    eye = torch.eye(3, dtype=rotations.dtype, device=rotations.device)
    return (rotations[:, 1:] - eye).reshape(rotations.shape[0], -1)


def forward_kinematics(
    rotations: torch.Tensor, joints_rest: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose the rest skeleton along the kinematic tree.

    Args:
        rotations: (N, J, 3, 3) local joint rotations (joint 0: the global orientation).
        joints_rest: (N, J, 3) rest joint positions [m].
        parents: (J,) parent indices, -1 for the root, parents before children.

    Returns:
        joints: (N, J, 3) posed joint positions [m] (root at its rest position).
        world_rotations: (N, J, 3, 3) each joint's accumulated rotation.
    """
    world_rot = [rotations[:, 0]]
    joints = [joints_rest[:, 0]]
    for j in range(1, rotations.shape[1]):
        p = int(parents[j])
        offset = joints_rest[:, j] - joints_rest[:, p]
        joints.append(joints[p] + (world_rot[p] @ offset[..., None])[..., 0])
        world_rot.append(world_rot[p] @ rotations[:, j])
    return torch.stack(joints, 1), torch.stack(world_rot, 1)


def pose_skeleton(global_orient, body_pose, betas, joint_template, joint_shapedirs, parents):
    """Shape and pose the skeleton: the reference of coin_warp.kernels.body.pose_skeleton.

    Args:
        global_orient: (N, 3) [rad]; body_pose: (N, J-1, 3) [rad]; betas: (N, B);
        joint_template: (J, 3) rest joints at betas = 0 [m]; joint_shapedirs: (J, 3, B) [m];
        parents: (J,).

    Returns:
        rotations (N, J, 3, 3), world_rotations (N, J, 3, 3), joints (N, J, 3),
        joints_rest (N, J, 3), transform_translation (N, J, 3) = joints - Rw joints_rest.
    """
    rotations = axis_angle_to_matrix(torch.cat([global_orient[:, None], body_pose], dim=1))
    joints_rest = joint_template + torch.einsum("nb,jkb->njk", betas, joint_shapedirs)
    joints, world_rotations = forward_kinematics(rotations, joints_rest, parents)
    # skinning's per-joint translation: the transform (Rw, t) takes a rest point to its posed place
    transform_translation = joints - (world_rotations @ joints_rest[..., None])[..., 0]
    return rotations, world_rotations, joints, joints_rest, transform_translation


def skin(weights: torch.Tensor, v_posed, rotations, translations) -> torch.Tensor:
    """(N, V, 3) rest-pose points skinned by per-joint (N, J, 3, 3) rotations, (N, J, 3) translations."""
    return linear_blend_skinning(v_posed, weights, torch.cat([rotations, translations[..., None]], dim=-1))


def linear_blend_skinning(v_posed: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """(N, V, 3) rest-pose vertices, (V, J) weights, (N, J, 3, 4) transforms -> (N, V, 3)."""
    blended = torch.einsum("vj,njab->nvab", weights, transforms)  # (N, V, 3, 4)
    return (blended[..., :3] @ v_posed[..., None])[..., 0] + blended[..., 3]
