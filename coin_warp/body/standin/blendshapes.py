"""Shape directions and pose correctives of the stand-in body.

Shape: each direction changes the parametric body -- bone offsets (segment lengths, breadths)
and the scale of each part about its joint (girth along the bone's radial axes, length along
its axis) -- and each vertex follows its bones, blended by the skinning weights:

    d(v) = sum_b w_b(v) [dJ_b + dT_b * (v - J_b)],   dJ_b = dJ_parent(b) + dS_b * (J_b - J_parent(b))

which is linear in the changes, so one unit of beta is exactly one such change.  The rest
bones lie along the world axes (legs and spine along y, arms along x, feet along z), so the
per-axis scales dS, dT are taken in world axes.  A constant vertical shift per direction
keeps the soles on y = 0.

Pose: per joint, a bulge along the vertex normal that grows with the bend (linear in the
trace of R - I) and leans to the outside of the bend (linear in the skew part of R - I), in
a Gaussian neighbourhood of the joint on the two parts it joins: about 1 cm on the outside
and -2 mm on the inside at 90 degrees, where linear blend skinning thins and folds a joint.
"""

from __future__ import annotations

import numpy as np

from coin_warp.body import skeleton

_J = skeleton.JOINT_NAMES.index
_PAIR = lambda name: (_J("left_" + name), _J("right_" + name))  # noqa: E731
TORSO = (_J("pelvis"), _J("spine1"), _J("spine2"), _J("spine3"))
THIGHS, SHINS = _PAIR("hip"), _PAIR("knee")
FEET = _PAIR("ankle") + _PAIR("foot")
UPPER_ARMS, FOREARMS = _PAIR("shoulder"), _PAIR("elbow")
HANDS = _PAIR("wrist") + _PAIR("hand")
COLLARS = _PAIR("collar")
NECK, HEAD = (_J("neck"),), (_J("head"),)
ALL = tuple(range(skeleton.NUM_JOINTS))

# Per-axis relative changes: radial about a vertical bone (x, z), about an arm (y, z), etc.
_RAD_V, _RAD_H, _ISO = (1.0, 0.0, 1.0), (0.0, 1.0, 1.0), (1.0, 1.0, 1.0)
_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _scaled(axes, amount):
    return tuple(amount * a for a in axes)


# name -> (offset changes {joints: per-axis}, part changes {joints: per-axis}, front only)
# per unit beta, which is about one standard deviation of adults.  Ordered by effect size
# (the RMS vertex displacement, which tests/body/test_builtin.py checks is non-increasing).
SPINE = (_J("spine1"), _J("spine2"), _J("spine3"), _J("neck"))
SHAPE_DIRECTIONS = (
    ("stature", {ALL: _scaled(_ISO, 0.035)}, {ALL: _scaled(_ISO, 0.035)}, False),
    ("leg length vs torso",
     {SHINS + _PAIR("ankle"): _scaled(_Y, 0.04), SPINE: _scaled(_Y, -0.03)},
     {THIGHS + SHINS: _scaled(_Y, 0.04), TORSO: _scaled(_Y, -0.03)}, False),
    ("shoulder width",
     {COLLARS + UPPER_ARMS: _scaled(_X, 0.10)},
     {COLLARS: _scaled(_X, 0.10), (_J("spine3"),): _scaled(_X, 0.04)}, False),
    ("weight",
     {THIGHS + UPPER_ARMS: _scaled(_X, 0.04)},
     {TORSO: _scaled(_RAD_V, 0.10), THIGHS: _scaled(_RAD_V, 0.09), SHINS: _scaled(_RAD_V, 0.06),
      UPPER_ARMS: _scaled(_RAD_H, 0.08), FOREARMS: _scaled(_RAD_H, 0.05), NECK: _scaled(_RAD_V, 0.06)}, False),
    ("arm length",
     {FOREARMS + HANDS: _scaled(_X, 0.05)},
     {UPPER_ARMS + FOREARMS: _scaled(_X, 0.05), HANDS: _scaled(_X, 0.04)}, False),
    ("hip width", {THIGHS: _scaled(_X, 0.10)}, {(_J("pelvis"),): _scaled(_X, 0.08)}, False),
    ("belly", {}, {(_J("spine1"),): _scaled(_Z, 0.25), (_J("pelvis"), _J("spine2")): _scaled(_Z, 0.12)}, True),
    ("limb thickness", {},
     {THIGHS + SHINS: _scaled(_RAD_V, 0.06), UPPER_ARMS + FOREARMS: _scaled(_RAD_H, 0.07)}, False),
    ("chest depth", {}, {(_J("spine2"), _J("spine3")): _scaled(_Z, 0.08)}, False),
    ("head size", {HEAD: _scaled(_Y, 0.03)}, {HEAD: _scaled(_ISO, 0.05), NECK: _scaled(_RAD_V, 0.03)}, False),
)  # fmt: skip
SHAPE_NAMES = tuple(d[0] for d in SHAPE_DIRECTIONS)

SOLE_HEIGHT = 0.004  # [m] vertices below this are the soles, kept on the ground
BULGE = 0.004  # [m] normal bulge at a 90 degree bend, all round the joint
OUTSIDE_LEAN = 0.006  # [m] extra on the outside of the bend (and taken off the inside)


def _expand(table: dict) -> np.ndarray:
    out = np.zeros((skeleton.NUM_JOINTS, 3))
    for joints, axes in table.items():
        out[list(joints)] += np.asarray(axes)
    return out


def shape_directions(
    verts: np.ndarray, weights: np.ndarray, joints: np.ndarray = skeleton.REST_JOINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Shape directions [m per unit beta] of the template ``verts`` and of its skeleton.

    Returns:
        (V, 3, 10) vertex directions (SMPL's shapedirs) and (24, 3, 10) the changes of the
        parametric skeleton itself, which the regressed joints should follow.
    """
    parents = skeleton.PARENTS
    dirs = np.zeros((len(verts), 3, len(SHAPE_DIRECTIONS)))
    joint_dirs = np.zeros((skeleton.NUM_JOINTS, 3, len(SHAPE_DIRECTIONS)))
    soles = verts[:, 1] < SOLE_HEIGHT
    for k, (_, offsets, parts, front_only) in enumerate(SHAPE_DIRECTIONS):
        dS, dT = _expand(offsets), _expand(parts)
        dJ = np.zeros((skeleton.NUM_JOINTS, 3))
        dJ[0] = dS[0] * joints[0]  # the root's offset is from the origin on the floor
        for j in range(1, skeleton.NUM_JOINTS):
            dJ[j] = dJ[parents[j]] + dS[j] * (joints[j] - joints[parents[j]])
        local = verts[:, None, :] - joints[None]  # (V, 24, 3)
        if front_only:
            local = local * np.array([1.0, 1.0, 0.0]) + np.maximum(local, 0.0) * np.array([0.0, 0.0, 1.0])
        d = np.einsum("vj,vjk->vk", weights, dJ[None] + dT[None] * local)
        lift = d[soles, 1].mean()
        d[:, 1] -= lift
        dJ[:, 1] -= lift
        dirs[:, :, k], joint_dirs[:, :, k] = d, dJ
    return dirs, joint_dirs


def _bend_directions() -> np.ndarray:
    """(24, 3) unit direction of each joint's bone in the rest pose (towards its child)."""
    kids = skeleton.children()
    out = np.zeros((skeleton.NUM_JOINTS, 3))
    for j in range(skeleton.NUM_JOINTS):
        name = skeleton.JOINT_NAMES[j]
        if kids[j] and name != "spine3":
            d = skeleton.REST_JOINTS[kids[j][0]] - skeleton.REST_JOINTS[j]
        elif name.endswith("foot"):
            d = np.array([0.0, 0.0, 1.0])
        elif name.endswith("hand"):
            d = np.array([1.0 if name.startswith("left") else -1.0, 0.0, 0.0])
        else:  # spine3 (towards the neck) and the head
            d = np.array([0.0, 1.0, 0.0])
        out[j] = d / np.linalg.norm(d)
    return out


def pose_correctives(
    verts: np.ndarray, normals: np.ndarray, weights: np.ndarray, joints: np.ndarray = skeleton.REST_JOINTS
) -> np.ndarray:
    """(V, 3, 207) pose correctives [m per unit of vec(R - I)] of the 23 body joints."""
    V = len(verts)
    posedirs = np.zeros((V, 3, 23, 3, 3))
    bones = _bend_directions()
    for j in range(1, skeleton.NUM_JOINTS):
        dist = np.linalg.norm(verts - joints[j], axis=1)
        sigma = np.clip(dist.min(), 0.03, 0.08)  # about the limb's radius at the joint
        region = weights[:, j] + weights[:, skeleton.PARENTS[j]]
        g = np.exp(-0.5 * (dist / sigma) ** 2) * np.minimum(region, 1.0)  # (V,)
        u = np.cross(bones[j], normals)  # a . u > 0 where the normal faces into the bend
        coef = np.zeros((V, 3, 3))
        for i in range(3):
            coef[:, i, i] = -0.5 * BULGE  # trace(R - I) = -2 at 90 degrees
        # the axis times sin(angle) from the skew part of R - I: a_0 = (M21 - M12) / 2, ...
        for axis, (r, c) in enumerate(((2, 1), (0, 2), (1, 0))):
            coef[:, r, c] -= 0.5 * OUTSIDE_LEAN * u[:, axis]
            coef[:, c, r] += 0.5 * OUTSIDE_LEAN * u[:, axis]
        posedirs[:, :, j - 1] = (g[:, None] * normals)[:, :, None, None] * coef[:, None]
    return posedirs.reshape(V, 3, skeleton.NUM_POSE_FEATURES)
