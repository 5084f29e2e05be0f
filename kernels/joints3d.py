"""L3D: confidence-weighted error of root-relative ("local") 3D joints against detected ones.

For frame n, joint j (estimated joints X, detected joints Y, root joint r, optional rotation A
taking the estimate's root-relative offsets into the detections' frame, e.g. world-to-camera):

    d_j = A (X_j - X_r) - (Y_j - Y_r)
    L3D = (1 / N) sum_n sum_j w_nj |d_j|^2                  [m^2 per frame]

Threads: one per frame, looping over joints; the backward (by hand) writes each joint's
gradient, the root's (minus the sum of the others') and the rotation's once per frame, with
no atomics. The per-frame parts are ``wp.func``s, shared with the fused ``body_losses``.
"""
from __future__ import annotations

import math
from typing import Any

import torch
import warp as wp

from coin_warp.kernels.launching import check_float_like, launch
from coin_warp.validate import InputError, check_range, check_tensor


@wp.func
def _offset(a: wp.array3d(dtype=Any), n: int, j: int, r: int, c: int):
    return a[n, j, c] - a[n, r, c]


@wp.func
def joints3d_frame(
    joints: wp.array3d(dtype=Any),  # (N, J, 3) estimated joints [m]
    target: wp.array3d(dtype=Any),  # (N, J, 3) detected joints [m]
    conf: wp.array2d(dtype=Any),  # (N, J) weights
    rot: wp.array3d(dtype=Any),  # (N, 3, 3) rotation applied to the estimate's offsets
    root: int,
    n: int,  # frame
):
    """Sum over frame n's joints of w |d_j|^2."""
    total = type(rot[n, 0, 0])(0.0)  # rot is always 3 x 3, J may be 0
    for j in range(joints.shape[1]):
        o0 = _offset(joints, n, j, root, 0)
        o1 = _offset(joints, n, j, root, 1)
        o2 = _offset(joints, n, j, root, 2)
        d0 = rot[n, 0, 0] * o0 + rot[n, 0, 1] * o1 + rot[n, 0, 2] * o2 - _offset(target, n, j, root, 0)
        d1 = rot[n, 1, 0] * o0 + rot[n, 1, 1] * o1 + rot[n, 1, 2] * o2 - _offset(target, n, j, root, 1)
        d2 = rot[n, 2, 0] * o0 + rot[n, 2, 1] * o1 + rot[n, 2, 2] * o2 - _offset(target, n, j, root, 2)
        total += conf[n, j] * (d0 * d0 + d1 * d1 + d2 * d2)
    return total


@wp.func
def joints3d_frame_grad(
    joints: wp.array3d(dtype=Any),  # (N, J, 3)
    target: wp.array3d(dtype=Any),  # (N, J, 3)
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array3d(dtype=Any),  # (N, 3, 3)
    root: int,
    n: int,  # frame
    g: Any,  # upstream gradient of frame n's sum
    # outputs, added to (this frame's entries belong to the calling thread alone)
    grad_joints: wp.array3d(dtype=Any),  # (N, J, 3)
    grad_rot: wp.array3d(dtype=Any),  # (N, 3, 3)
):
    """Add the gradient of ``g * joints3d_frame(...)`` to frame n's joints and rotation."""
    zero = type(g)(0.0)
    g2 = g * type(g)(2.0)
    root0 = zero
    root1 = zero
    root2 = zero
    # the rotation's gradient, summed over joints in registers
    ga00 = zero
    ga01 = zero
    ga02 = zero
    ga10 = zero
    ga11 = zero
    ga12 = zero
    ga20 = zero
    ga21 = zero
    ga22 = zero
    for j in range(joints.shape[1]):
        o0 = _offset(joints, n, j, root, 0)
        o1 = _offset(joints, n, j, root, 1)
        o2 = _offset(joints, n, j, root, 2)
        d0 = rot[n, 0, 0] * o0 + rot[n, 0, 1] * o1 + rot[n, 0, 2] * o2 - _offset(target, n, j, root, 0)
        d1 = rot[n, 1, 0] * o0 + rot[n, 1, 1] * o1 + rot[n, 1, 2] * o2 - _offset(target, n, j, root, 1)
        d2 = rot[n, 2, 0] * o0 + rot[n, 2, 1] * o1 + rot[n, 2, 2] * o2 - _offset(target, n, j, root, 2)
        w = g2 * conf[n, j]
        gd0 = w * d0
        gd1 = w * d1
        gd2 = w * d2
        # gradient of the offset: A^T gd; the root gets minus the sum of them
        go0 = rot[n, 0, 0] * gd0 + rot[n, 1, 0] * gd1 + rot[n, 2, 0] * gd2
        go1 = rot[n, 0, 1] * gd0 + rot[n, 1, 1] * gd1 + rot[n, 2, 1] * gd2
        go2 = rot[n, 0, 2] * gd0 + rot[n, 1, 2] * gd1 + rot[n, 2, 2] * gd2
        grad_joints[n, j, 0] = grad_joints[n, j, 0] + go0
        grad_joints[n, j, 1] = grad_joints[n, j, 1] + go1
        grad_joints[n, j, 2] = grad_joints[n, j, 2] + go2
        root0 -= go0
        root1 -= go1
        root2 -= go2
        ga00 += gd0 * o0
        ga01 += gd0 * o1
        ga02 += gd0 * o2
        ga10 += gd1 * o0
        ga11 += gd1 * o1
        ga12 += gd1 * o2
        ga20 += gd2 * o0
        ga21 += gd2 * o1
        ga22 += gd2 * o2
    # the root's own offset is exactly zero, so its term above added nothing to itself
    grad_joints[n, root, 0] = grad_joints[n, root, 0] + root0
    grad_joints[n, root, 1] = grad_joints[n, root, 1] + root1
    grad_joints[n, root, 2] = grad_joints[n, root, 2] + root2
    grad_rot[n, 0, 0] = grad_rot[n, 0, 0] + ga00
    grad_rot[n, 0, 1] = grad_rot[n, 0, 1] + ga01
    grad_rot[n, 0, 2] = grad_rot[n, 0, 2] + ga02
    grad_rot[n, 1, 0] = grad_rot[n, 1, 0] + ga10
    grad_rot[n, 1, 1] = grad_rot[n, 1, 1] + ga11
    grad_rot[n, 1, 2] = grad_rot[n, 1, 2] + ga12
    grad_rot[n, 2, 0] = grad_rot[n, 2, 0] + ga20
    grad_rot[n, 2, 1] = grad_rot[n, 2, 1] + ga21
    grad_rot[n, 2, 2] = grad_rot[n, 2, 2] + ga22


@wp.kernel
def joints3d_forward(
    joints: wp.array3d(dtype=Any),  # (N, J, 3)
    target: wp.array3d(dtype=Any),  # (N, J, 3)
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array3d(dtype=Any),  # (N, 3, 3)
    root: int,
    # outputs
    frame_loss: wp.array(dtype=Any),  # (N,)
):
    n = wp.tid()
    frame_loss[n] = joints3d_frame(joints, target, conf, rot, root, n)


@wp.kernel
def joints3d_backward(
    joints: wp.array3d(dtype=Any),  # (N, J, 3)
    target: wp.array3d(dtype=Any),  # (N, J, 3)
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array3d(dtype=Any),  # (N, 3, 3)
    root: int,
    grad_out: wp.array(dtype=Any),  # (1,) upstream gradient of the loss
    inv_frames: Any,  # 1 / N
    # outputs, zero-initialised
    grad_joints: wp.array3d(dtype=Any),  # (N, J, 3)
    grad_rot: wp.array3d(dtype=Any),  # (N, 3, 3)
):
    n = wp.tid()
    joints3d_frame_grad(joints, target, conf, rot, root, n, grad_out[0] * inv_frames, grad_joints, grad_rot)


class _Joints3D(torch.autograd.Function):
    """Bridge: one forward launch (per-frame sums, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, joints, target, conf, rot, root):
        n = joints.shape[0]
        frame_loss = torch.empty(n, dtype=joints.dtype, device=joints.device)
        launch(joints3d_forward, n, [joints, target, conf, rot, root, frame_loss], joints)
        ctx.save_for_backward(joints, target, conf, rot)
        ctx.root = root
        return frame_loss.sum() / n

    @staticmethod
    def backward(ctx, grad_out):
        joints, target, conf, rot = ctx.saved_tensors
        n = joints.shape[0]
        grad_joints = torch.zeros_like(joints)
        grad_rot = torch.zeros_like(rot)
        launch(
            joints3d_backward, n,
            [joints, target, conf, rot, ctx.root, grad_out.reshape(1).contiguous(), 1.0 / n, grad_joints, grad_rot], joints,
        )  # fmt: skip
        return grad_joints, None, None, grad_rot, None


def joints3d_loss(
    joints: torch.Tensor,
    target: torch.Tensor,
    conf: torch.Tensor,
    *,
    rotation: torch.Tensor | None = None,
    root: int = 0,
    check_values: bool = True,
) -> torch.Tensor:
    """L3D, averaged over frames (formula in the module docstring).

    Args:
        joints: (*F, J, 3) estimated joints [m], any frame (world or camera); F = (T,) or (B, T).
        target: (*F, J, 3) detected joints [m] in the detector's frame; a constant.
        conf: (*F, J) weights >= 0 (detector confidences); a constant.
        rotation: optional (*F, 3, 3) rotation taking the estimate's root-relative offsets into
            the detector's frame (e.g. the world-to-camera rotation); identity when None.
        root: index of the root joint the offsets are taken from (SMPL's pelvis: 0).
        check_values: also check finiteness and ranges (a device sync on CUDA).

    Returns:
        Scalar loss [m^2 per frame], differentiable w.r.t. joints and rotation.
    """
    if joints.dim() < 3:
        raise InputError(f"joints: expected shape (*F, J, 3), got {tuple(joints.shape)}")
    frames = tuple(joints.shape[:-2])
    nj = joints.shape[-2]
    check_tensor("joints", joints, (*frames, nj, 3), finite=check_values)
    check_tensor("target", target, (*frames, nj, 3), finite=check_values)
    check_tensor("conf", conf, (*frames, nj), finite=check_values)
    check_float_like("target", target, joints)
    check_float_like("conf", conf, joints)
    if not 0 <= root < nj:
        raise InputError(f"root: expected a joint index in [0, {nj}), got {root}")
    n = math.prod(frames)
    if n == 0:
        raise InputError(f"joints: expected at least one frame, got shape {tuple(joints.shape)}")
    if check_values:
        check_range("conf", conf, 0.0, float("inf"))
    if rotation is None:
        rot = torch.eye(3, dtype=joints.dtype, device=joints.device).expand(n, 3, 3).contiguous()
    else:
        check_tensor("rotation", rotation, (*frames, 3, 3), finite=check_values)
        check_float_like("rotation", rotation, joints)
        rot = rotation.reshape(n, 3, 3).contiguous()
    return _Joints3D.apply(
        joints.reshape(n, nj, 3).contiguous(),
        target.reshape(n, nj, 3).detach().contiguous(),
        conf.reshape(n, nj).detach().contiguous(),
        rot,
        int(root),
    )
