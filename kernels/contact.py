"""Lcontact: contact joints should not move between consecutive frames while in contact.

For window b, frame t, contact joint k (joint index j_k, contact probability c in [0, 1]):

    d_t = X_{t+1, j_k} - X_{t, j_k}                        (world displacement [m])
    w_t = c_{t, k} c_{t+1, k}                              (in contact on both frames)
    Lcontact = 1 / (B (T - 1)) sum_b sum_{t < T-1} sum_k w_t |d_t|^2

The paper's labels f are SMPL's ankles and toes (``CONTACT_JOINTS`` = 7, 8, 10, 11). The
product weight means a foot lifting off (contact on t, none on t+1) is not held back.

Threads: one per (window, frame). The backward kernel (by hand) gathers the two
displacements a joint takes part in, so every gradient entry is written once, no atomics.
"""
from __future__ import annotations

from typing import Any

import torch
import warp as wp

from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.kernels.launching import check_float_like, launch
from coin_warp.validate import InputError, check_range, check_tensor


@wp.func
def _step_norm2(joints: wp.array4d(dtype=Any), b: int, t: int, j: int):
    """|X_{t+1, j} - X_{t, j}|^2."""
    d0 = joints[b, t + 1, j, 0] - joints[b, t, j, 0]
    d1 = joints[b, t + 1, j, 1] - joints[b, t, j, 1]
    d2 = joints[b, t + 1, j, 2] - joints[b, t, j, 2]
    return d0 * d0 + d1 * d1 + d2 * d2


@wp.kernel
def contact_forward(
    joints: wp.array4d(dtype=Any),  # (B, T, J, 3) world joints [m]
    contact: wp.array3d(dtype=Any),  # (B, T, C) contact probabilities
    contact_joints: wp.array(dtype=wp.int32),  # (C,) joint index of each contact label
    # outputs
    frame_loss: wp.array2d(dtype=Any),  # (B, T) the frame's term (zero on the last frame)
):
    b, t = wp.tid()
    total = type(frame_loss[b, t])(0.0)
    if t + 1 < joints.shape[1]:
        for k in range(contact_joints.shape[0]):
            w = contact[b, t, k] * contact[b, t + 1, k]
            total += w * _step_norm2(joints, b, t, contact_joints[k])
    frame_loss[b, t] = total


@wp.kernel
def contact_backward(
    joints: wp.array4d(dtype=Any),  # (B, T, J, 3)
    contact: wp.array3d(dtype=Any),  # (B, T, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    scale: wp.array(dtype=Any),  # (1,) upstream gradient times 1/(B (T-1))
    # outputs
    grad_joints: wp.array4d(dtype=Any),  # (B, T, J, 3), zero-initialised (non-contact joints stay 0)
    grad_contact: wp.array3d(dtype=Any),  # (B, T, C)
):
    b, t = wp.tid()
    g = scale[0]
    zero = type(g)(0.0)
    two_g = type(g)(2.0) * g
    last = joints.shape[1] - 1
    for k in range(contact_joints.shape[0]):
        j = contact_joints[k]
        w_prev = zero  # weight of the step t-1 -> t, where X_t is the end point
        w_next = zero  # weight of the step t -> t+1, where X_t is the start point
        gc = zero
        if t > 0:
            w_prev = contact[b, t - 1, k] * contact[b, t, k]
            gc += contact[b, t - 1, k] * _step_norm2(joints, b, t - 1, j)
        if t < last:
            w_next = contact[b, t, k] * contact[b, t + 1, k]
            gc += contact[b, t + 1, k] * _step_norm2(joints, b, t, j)
        grad_contact[b, t, k] = g * gc
        for c in range(3):
            step_prev = zero
            step_next = zero
            if t > 0:
                step_prev = joints[b, t, j, c] - joints[b, t - 1, j, c]
            if t < last:
                step_next = joints[b, t + 1, j, c] - joints[b, t, j, c]
            grad_joints[b, t, j, c] = two_g * (w_prev * step_prev - w_next * step_next)


class _Contact(torch.autograd.Function):
    """Bridge: one forward launch (per-frame terms, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, joints, contact, contact_joints):
        nb, nt = joints.shape[:2]
        frame_loss = torch.empty(nb, nt, dtype=joints.dtype, device=joints.device)
        launch(contact_forward, (nb, nt), [joints, contact, contact_joints, frame_loss], joints)
        ctx.save_for_backward(joints, contact, contact_joints)
        return frame_loss.sum() / (nb * (nt - 1))

    @staticmethod
    def backward(ctx, grad_out):
        joints, contact, contact_joints = ctx.saved_tensors
        nb, nt = joints.shape[:2]
        scale = (grad_out / (nb * (nt - 1))).reshape(1).to(joints.dtype).contiguous()
        grad_joints = torch.zeros_like(joints)
        grad_contact = torch.empty_like(contact)
        launch(contact_backward, (nb, nt), [joints, contact, contact_joints, scale, grad_joints, grad_contact], joints)
        return grad_joints, grad_contact, None


def contact_loss(
    joints: torch.Tensor,
    contact: torch.Tensor,
    *,
    contact_joints=CONTACT_JOINTS,
    check_values: bool = True,
) -> torch.Tensor:
    """Lcontact, averaged over consecutive frame pairs (formula in the module docstring).

    Args:
        joints: (T, J, 3) or (B, T, J, 3) world joints [m], T >= 2.
        contact: (T, C) or (B, T, C) contact labels or probabilities in [0, 1]; differentiable
            too (the paper's f are part of the motion H, though its labels come from the prior).
        contact_joints: C distinct joint indices the labels refer to (default: SMPL's ankles, toes).
        check_values: also check finiteness and ranges (a device sync on CUDA).

    Returns:
        Scalar loss [m^2 per frame pair].
    """
    if joints.dim() == 3:
        joints = joints.unsqueeze(0)
        if contact.dim() != 2:
            raise InputError(f"contact: expected shape (T, C) for joints of shape (T, J, 3), got {tuple(contact.shape)}")
        contact = contact.unsqueeze(0)
    if joints.dim() != 4:
        raise InputError(f"joints: expected shape (T, J, 3) or (B, T, J, 3), got {tuple(joints.shape)}")
    nb, nt, nj = joints.shape[:3]
    index = torch.as_tensor(contact_joints, dtype=torch.int64).reshape(-1)
    nc = index.numel()
    check_tensor("joints", joints, (nb, nt, nj, 3), finite=check_values)
    check_tensor("contact", contact, (nb, nt, nc), finite=check_values)
    check_float_like("contact", contact, joints)
    if nt < 2:
        raise InputError(f"joints: expected at least 2 frames for a velocity, got {nt}")
    if nc and (int(index.min()) < 0 or int(index.max()) >= nj or index.unique().numel() != nc):
        raise InputError(f"contact_joints: expected distinct indices in [0, {nj}), got {index.tolist()}")
    if check_values:
        check_range("contact", contact, 0.0, 1.0)
    return _Contact.apply(
        joints.contiguous(), contact.contiguous(), index.to(device=joints.device, dtype=torch.int32)
    )
