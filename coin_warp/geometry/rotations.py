"""Rotation conversions in plain torch (the reference the Warp kernels are checked against).

Conventions: rotation matrices act on column vectors (x' = R x); axis-angle vectors r have
angle |r| in radians; the 6D representation is the first two columns of R (Zhou et al. 2019),
stored as (..., 6) = [R[:, 0], R[:, 1]].
"""

from __future__ import annotations

import numpy as np
import torch

# Below this squared angle, Rodrigues' coefficients come from their Taylor series:
# sin(t)/t and (1-cos t)/t^2 lose all precision near zero in float32.
_SMALL_ANGLE_SQ = 1e-6


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) vectors -> (..., 3, 3) cross-product matrices: the matrix of v, times x, is v x x."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) rotation, R = I + a K + b K^2 with K = skew(r).

    a = sin(t)/t and b = (1 - cos t)/t^2 (t = |r|) are evaluated from their series near
    zero, so the result and its gradient stay exact at and around the identity.
    """
    theta_sq = (r * r).sum(-1, keepdim=True)
    small = theta_sq < _SMALL_ANGLE_SQ
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(safe_sq)
    a = torch.where(small, 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0, (1.0 - torch.cos(theta)) / safe_sq)
    K = skew(r)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand(K.shape)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 3) axis-angle with angle in [0, pi].

    Goes through the unit quaternion (stable for every angle, including pi, unlike the
    trace/antisymmetric-part formula).
    """
    q = _matrix_to_quaternion(R)
    w, xyz = q[..., :1], q[..., 1:]
    # q and -q are the same rotation: take w >= 0 so the angle is at most pi.
    sign = torch.where(w < 0, -torch.ones_like(w), torch.ones_like(w))
    w, xyz = w * sign, xyz * sign
    s = torch.linalg.norm(xyz, dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, w)
    # angle / sin(angle/2) -> 2 as s -> 0
    scale = torch.where(s > 1e-8, angle / s.clamp_min(1e-12), 2.0 / w.clamp_min(1e-12))
    return xyz * scale


def _matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 4) unit quaternion (w, x, y, z), by the largest-diagonal branch."""
    m = R.reshape(R.shape[:-2] + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    # Four candidates, each well conditioned when its own leading component is large.
    cand = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )
    diag = torch.stack([m00 + m11 + m22, m00, m11, m22], -1)
    best = diag.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    return q / torch.linalg.norm(q, dim=-1, keepdim=True)


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two stored columns."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def matrix_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (x, y, z, w) with w >= 0 (numpy; glTF's and TUM's order).

    Each is read off by the branch of its largest component (Shepperd's method), which stays
    exact where w is 0: a camera turned half-way round, as a glTF camera facing a person
    often is, has a rotation of 180 degrees about some axis after the axis flip.
    """
    m = R.reshape(-1, 3, 3).astype(np.float64)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    # candidate (x, y, z, w) * 4 * (its leading component), one per branch
    candidates = np.stack(
        [
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),  # w largest
            np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),  # x largest
            np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),  # y largest
            np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),  # z largest
        ],
        1,
    )
    best = np.stack([m00 + m11 + m22, m00, m11, m22], -1).argmax(-1)
    q = candidates[np.arange(len(m)), best]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = q * np.where(q[:, 3:] < 0, -1.0, 1.0)  # w >= 0 (a caller may then make neighbours agree)
    return q.reshape(R.shape[:-2] + (4,))
