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

from coin_warp.kernels.launching import check_float_like, element_kinds, launch
from coin_warp.validate import InputError, check_range, check_tensor

# Every backward here is hand-written: don't compile Warp's adjoints.
wp.set_module_options({"enable_backward": False})


@wp.func
def joint_residual(
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 estimated joints [m]
    target: wp.array2d(dtype=Any),  # (N, J) vec3 detected joints [m]
    A: Any,  # mat33 frame n's rotation of the estimate's offsets
    root: int,
    n: int,  # frame
    j: int,  # joint
):
    """Joint j's root-relative offset o = X_j - X_r and its residual d_j = A o - (Y_j - Y_r)."""
    o = joints[n, j] - joints[n, root]
    return o, A * o - (target[n, j] - target[n, root])


@wp.func
def joints3d_frame(
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 estimated joints [m]
    target: wp.array2d(dtype=Any),  # (N, J) vec3 detected joints [m]
    conf: wp.array2d(dtype=Any),  # (N, J) weights
    rot: wp.array(dtype=Any),  # (N,) mat33 rotation applied to the estimate's offsets
    root: int,
    n: int,  # frame
):
    """Sum over frame n's joints of w |d_j|^2."""
    A = rot[n]
    total = type(A[0, 0])(0.0)  # rot is always there, J may be 0
    for j in range(joints.shape[1]):
        o, d = joint_residual(joints, target, A, root, n, j)
        total += conf[n, j] * wp.dot(d, d)
    return total


@wp.func
def joints3d_frame_grad(
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    target: wp.array2d(dtype=Any),  # (N, J) vec3
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array(dtype=Any),  # (N,) mat33
    root: int,
    n: int,  # frame
    g: Any,  # upstream gradient of frame n's sum
    # outputs, added to (this frame's entries belong to the calling thread alone)
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
):
    """Add the gradient of ``g * joints3d_frame(...)`` to frame n's joints and rotation."""
    g2 = g * type(g)(2.0)
    A = rot[n]
    At = wp.transpose(A)
    grad_root = type(A[0])()
    grad_A = type(A)()  # the rotation's gradient, summed over joints in registers
    for j in range(joints.shape[1]):
        o, d = joint_residual(joints, target, A, root, n, j)
        gd = (g2 * conf[n, j]) * d
        # gradient of the offset: A^T gd; the root gets minus the sum of them
        go = At * gd
        grad_joints[n, j] = grad_joints[n, j] + go
        grad_root = grad_root - go
        grad_A = grad_A + wp.outer(gd, o)
    # the root's own offset is exactly zero, so its term above added nothing to itself
    grad_joints[n, root] = grad_joints[n, root] + grad_root
    grad_rot[n] = grad_rot[n] + grad_A


@wp.kernel
def joints3d_forward(
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    target: wp.array2d(dtype=Any),  # (N, J) vec3
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array(dtype=Any),  # (N,) mat33
    root: int,
    # outputs
    frame_loss: wp.array(dtype=Any),  # (N,)
):
    """Each frame's L3D sum over joints; a thread per frame."""
    n = wp.tid()
    frame_loss[n] = joints3d_frame(joints, target, conf, rot, root, n)


@wp.kernel
def joints3d_backward(
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    target: wp.array2d(dtype=Any),  # (N, J) vec3
    conf: wp.array2d(dtype=Any),  # (N, J)
    rot: wp.array(dtype=Any),  # (N,) mat33
    root: int,
    grad_out: wp.array(dtype=Any),  # (1,) upstream gradient of the loss
    inv_frames: Any,  # 1 / N
    # accumulators, zero on entry
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
):
    """L3D's gradients for joints and camera rotations; a thread per frame, writing only its own rows."""
    n = wp.tid()
    joints3d_frame_grad(joints, target, conf, rot, root, n, grad_out[0] * inv_frames, grad_joints, grad_rot)


element_kinds(joints3d_forward, joints="v", target="v", rot="m")
element_kinds(joints3d_backward, joints="v", target="v", rot="m", grad_joints="v", grad_rot="m")


class _Joints3D(torch.autograd.Function):
    """Bridge: one forward launch (per-frame sums, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, joints, target, conf, rot, root):
        n = joints.shape[0]
        frame_loss = torch.empty(n, dtype=joints.dtype, device=joints.device)
        launch(joints3d_forward, n, inputs=[joints, target, conf, rot, root], outputs=[frame_loss], like=joints)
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
            joints3d_backward,
            n,
            inputs=[joints, target, conf, rot, ctx.root, grad_out.reshape(1).contiguous(), 1.0 / n],
            accumulators=[grad_joints, grad_rot],
            like=joints,
        )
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
