"""SMPL's 24-joint kinematic tree, joint order and the built-in body's rest skeleton.

The rest skeleton is our own, from public anthropometric proportions (segment lengths as
fractions of standing height, after Drillis & Contini), for a 1.70 m person standing in
SMPL's rest pose (a T-pose facing +z, Y up, left side at +x) with the soles on y = 0.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)  # fmt: skip
NUM_JOINTS = 24
NUM_BODY_JOINTS = 23  # all but the root: body_pose is (N, 23, 3)
NUM_BETAS = 10
NUM_POSE_FEATURES = 9 * NUM_BODY_JOINTS  # (R - I) of the 23 body joints: 207

# parent of each joint (-1 for the root); every parent comes before its children
PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21], dtype=np.int64)

# The paper's foot-contact labels f: both ankles and both toes (SMPL's "foot" joints).
CONTACT_JOINTS = (7, 8, 10, 11)

STANDING_HEIGHT = 1.70  # [m] of the built-in body at betas = 0

# (24, 3) rest joint positions [m] of the built-in body at betas = 0.
REST_JOINTS = np.array(
    [
        [0.000, 0.950, 0.000],  # pelvis
        [0.085, 0.870, -0.005],  # left_hip
        [-0.085, 0.870, -0.005],  # right_hip
        [0.000, 1.070, -0.015],  # spine1
        [0.095, 0.485, 0.005],  # left_knee
        [-0.095, 0.485, 0.005],  # right_knee
        [0.000, 1.195, -0.005],  # spine2
        [0.100, 0.075, -0.030],  # left_ankle
        [-0.100, 0.075, -0.030],  # right_ankle
        [0.000, 1.260, 0.005],  # spine3
        [0.110, 0.025, 0.105],  # left_foot (ball of the foot)
        [-0.110, 0.025, 0.105],  # right_foot
        [0.000, 1.470, -0.015],  # neck
        [0.070, 1.390, -0.005],  # left_collar
        [-0.070, 1.390, -0.005],  # right_collar
        [0.000, 1.560, 0.020],  # head
        [0.180, 1.410, -0.015],  # left_shoulder
        [-0.180, 1.410, -0.015],  # right_shoulder
        [0.440, 1.410, -0.025],  # left_elbow
        [-0.440, 1.410, -0.025],  # right_elbow
        [0.690, 1.410, -0.015],  # left_wrist
        [-0.690, 1.410, -0.015],  # right_wrist
        [0.775, 1.405, -0.015],  # left_hand
        [-0.775, 1.405, -0.015],  # right_hand
    ],
    dtype=np.float64,
)


def children(parents: np.ndarray = PARENTS) -> list[list[int]]:
    """Children of each joint in the tree given by ``parents``."""
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[int(p)].append(j)
    return kids
