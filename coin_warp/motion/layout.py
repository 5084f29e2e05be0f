"""Where each part of the motion H lives in the prior's per-frame feature vector.

One frame of H = [tau, Phi, theta, f] becomes FEATURE_DIM = 151 numbers:

    [0:3]     tau    root translation in the window's canonical frame [m] (y: height above the ground)
    [3:9]     Phi    root (global) orientation, 6D
    [9:147]   theta  the 23 body joints' local rotations, 6D each (SMPL order, joint j at 9 + 6 (j-1))
    [147:151] f      foot contacts of SMPL joints 7, 8, 10, 11 (ankles, feet), 0 or 1

The mask helpers here are the one place that says which feature dimensions a piece of
evidence covers: the control branch's training augmentation and COIN-SDS's visibility masks
(from 2D keypoint confidences per joint) both build their masks through them.
"""

from __future__ import annotations

import torch

from coin_warp.body.skeleton import CONTACT_JOINTS, NUM_JOINTS
from coin_warp.validate import InputError, check_shape

TRANSL = slice(0, 3)
ROOT_ORIENT = slice(3, 9)
BODY_POSE = slice(9, 9 + 6 * (NUM_JOINTS - 1))
CONTACTS = slice(BODY_POSE.stop, BODY_POSE.stop + len(CONTACT_JOINTS))
FEATURE_DIM = CONTACTS.stop  # 151

# Hips, knees, ankles and feet: the "lower half of the body" of the paper's masking.
LOWER_BODY_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11)
BODY_JOINTS = tuple(range(1, NUM_JOINTS))


def joint_slice(joint: int) -> slice:
    """Feature dims of one joint's rotation: joint 0 is the root orientation Phi."""
    if not 0 <= joint < NUM_JOINTS:
        raise InputError(f"joint: expected an SMPL joint index in [0, {NUM_JOINTS}), got {joint}")
    start = ROOT_ORIENT.start + 6 * joint
    return slice(start, start + 6)


def joint_of_dim() -> torch.Tensor:
    """(FEATURE_DIM,) int64: the SMPL joint each dim belongs to; -1 for the translation.

    A contact label belongs to its foot joint, so hiding a foot also hides its contact.
    """
    owner = torch.full((FEATURE_DIM,), -1, dtype=torch.int64)
    for j in range(NUM_JOINTS):
        owner[joint_slice(j)] = j
    for i, j in enumerate(CONTACT_JOINTS):
        owner[CONTACTS.start + i] = j
    return owner


def feature_values(trajectory: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Spread per-frame trajectory values and per-joint values over the feature dims.

    Args:
        trajectory: (..., T) one value per frame for the root translation tau.
        joints: (..., T, 24) one value per joint rotation (j = 0: the root orientation Phi);
            contact labels take their foot joint's value.

    Returns:
        (..., T, FEATURE_DIM) float32: each dim holds the value of the part it belongs to.
    """
    check_shape("joints", joints, tuple(trajectory.shape) + (NUM_JOINTS,))
    joints = joints.to(torch.float32)
    owner = joint_of_dim().to(joints.device)
    per_dim = joints[..., owner.clamp_min(0)]  # (..., T, D)
    traj = trajectory.to(torch.float32)[..., None].expand(per_dim.shape)
    return torch.where(owner >= 0, per_dim, traj)


def feature_mask(trajectory_visible: torch.Tensor, joints_visible: torch.Tensor) -> torch.Tensor:
    """Per-dim visibility mask from per-frame trajectory and per-joint visibility.

    Args:
        trajectory_visible: (..., T) bool or {0, 1}: the root translation tau is observed.
        joints_visible: (..., T, 24) bool or {0, 1}: joint j's rotation is observed
            (j = 0: the root orientation Phi); contact labels follow their foot joints.

    Returns:
        (..., T, FEATURE_DIM) float mask, 1 where observed.
    """
    check_shape("joints_visible", joints_visible, tuple(trajectory_visible.shape) + (NUM_JOINTS,))
    return feature_values(trajectory_visible, joints_visible)
