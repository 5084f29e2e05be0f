"""Lcontact: contact joints should not move between consecutive frames while in contact.

For window b, frame t, contact joint k (joint index j_k, contact probability c in [0, 1]):

    d_t = X_{t+1, j_k} - X_{t, j_k}                        (world displacement [m])
    w_t = c_{t, k} c_{t+1, k}                              (in contact on both frames)
    Lcontact = 1 / (B (T - 1)) sum_b sum_{t < T-1} sum_k w_t |d_t|^2

The paper's labels f are SMPL's ankles and toes (``CONTACT_JOINTS`` = 7, 8, 10, 11). The
product weight means a foot lifting off (contact on t, none on t+1) is not held back.

Threads: one per (window, frame), windows flattened into frames. The backward (by hand)
gathers the two displacements a joint takes part in, so every gradient entry is written
once, no atomics. The per-frame parts are ``wp.func``s, shared with ``body_losses``.
"""

from __future__ import annotations

import functools
from typing import Any

import torch
import warp as wp

from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.kernels.launching import check_float_like, element_kinds, launch
from coin_warp.validate import InputError, check_range, check_tensor

# Every backward here is hand-written: don't compile Warp's adjoints.
wp.set_module_options({"enable_backward": False})


@wp.func
def joint_step(joints: wp.array2d(dtype=Any), n: int, j: int):
    """X_{n+1, j} - X_{n, j} (frames flattened: n + 1 is the next frame of the same window)."""
    return joints[n + 1, j] - joints[n, j]


@wp.func
def contact_frame(
    joints: wp.array2d(dtype=Any),  # (B*T, J) vec3 world joints [m], windows flattened
    contact: wp.array2d(dtype=Any),  # (B*T, C) contact probabilities
    contact_joints: wp.array(dtype=wp.int32),  # (C,) joint index of each contact label
    n: int,  # flattened frame b*T + t
    t: int,  # frame within its window
    window: int,  # T
):
    """Frame n's term: the weighted squared step to the next frame (zero on a window's last)."""
    total = type(joints[n, 0][0])(0.0)  # J >= 1 is checked; C may be 0
    if t + 1 < window:
        for k in range(contact_joints.shape[0]):
            d = joint_step(joints, n, contact_joints[k])
            total += contact[n, k] * contact[n + 1, k] * wp.dot(d, d)
    return total


@wp.func
def contact_label_grad(
    joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    contact: wp.array2d(dtype=Any),  # (B*T, C)
    n: int,
    t: int,
    window: int,
    k: int,  # contact label
    j: int,  # its joint
):
    """Label k at frame n's gradients, from the two steps X_n takes part in.

    Returns d(term)/dc_n and the sum of w d (+ where X_n ends a step, - where it starts one;
    d(term)/dX_n = 2 of it).
    """
    gc = type(contact[n, k])(0.0)
    gx = type(joints[n, j])()
    if t > 0:  # the step n-1 -> n, where X_n is the end point
        d = joint_step(joints, n - 1, j)
        gc += contact[n - 1, k] * wp.dot(d, d)
        gx = gx + (contact[n - 1, k] * contact[n, k]) * d
    if t + 1 < window:  # the step n -> n+1, where X_n is the start point
        d = joint_step(joints, n, j)
        gc += contact[n + 1, k] * wp.dot(d, d)
        gx = gx - (contact[n, k] * contact[n + 1, k]) * d
    return gc, gx


@wp.func
def contact_frame_grad(
    joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    contact: wp.array2d(dtype=Any),  # (B*T, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    n: int,
    t: int,
    window: int,
    g: Any,  # upstream gradient of every frame's term
    # outputs, added to (frame n's entries belong to the calling thread alone)
    grad_joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    grad_contact: wp.array2d(dtype=Any),  # (B*T, C)
):
    """Add frame n's gradient, gathered from the two steps X_n takes part in (no atomics)."""
    two_g = type(g)(2.0) * g
    for k in range(contact_joints.shape[0]):
        j = contact_joints[k]
        gc, gx = contact_label_grad(joints, contact, n, t, window, k, j)
        grad_contact[n, k] = grad_contact[n, k] + g * gc
        grad_joints[n, j] = grad_joints[n, j] + two_g * gx


@wp.kernel
def contact_forward(
    joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    contact: wp.array2d(dtype=Any),  # (B*T, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,  # T
    # outputs
    frame_loss: wp.array(dtype=Any),  # (B*T,)
):
    """Each frame's Lcontact term (its step to the next frame); a thread per frame."""
    n = wp.tid()
    frame_loss[n] = contact_frame(joints, contact, contact_joints, n, n % window, window)


@wp.kernel
def contact_backward(
    joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    contact: wp.array2d(dtype=Any),  # (B*T, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,
    grad_out: wp.array(dtype=Any),  # (1,) upstream gradient of the loss
    inv_pairs: Any,  # 1 / (B (T-1))
    # accumulators, zero on entry
    grad_joints: wp.array2d(dtype=Any),  # (B*T, J) vec3
    grad_contact: wp.array2d(dtype=Any),  # (B*T, C)
):
    """Lcontact's gradients for joints and labels; a thread per frame, writing only its own rows."""
    n = wp.tid()
    g = grad_out[0] * inv_pairs
    contact_frame_grad(joints, contact, contact_joints, n, n % window, window, g, grad_joints, grad_contact)


element_kinds(contact_forward, joints="v")
element_kinds(contact_backward, joints="v", grad_joints="v")


def contact_index(contact_joints, num_joints: int, device: torch.device) -> torch.Tensor:
    """The (C,) int32 index of ``contact_joints`` on ``device``; checked once per (indices, J, device), cached."""
    if isinstance(contact_joints, tuple) and all(type(j) is int for j in contact_joints):
        key = contact_joints  # the common case (CONTACT_JOINTS): no tensor round trip
    else:
        key = tuple(int(j) for j in torch.as_tensor(contact_joints).reshape(-1).tolist())
    return _contact_index(key, num_joints, torch.device(device))


@functools.lru_cache(maxsize=64)
def _contact_index(joints: tuple[int, ...], num_joints: int, device: torch.device) -> torch.Tensor:
    if any(not 0 <= j < num_joints for j in joints) or len(set(joints)) != len(joints):
        raise InputError(f"contact_joints: expected distinct indices in [0, {num_joints}), got {list(joints)}")
    return torch.tensor(joints, dtype=torch.int32, device=device)


class _Contact(torch.autograd.Function):
    """Bridge: one forward launch (per-frame terms, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, joints, contact, contact_joints):
        nb, nt, nj = joints.shape[:3]
        flat_joints = joints.reshape(nb * nt, nj, 3)
        flat_contact = contact.reshape(nb * nt, -1)
        frame_loss = torch.empty(nb * nt, dtype=joints.dtype, device=joints.device)
        launch(
            contact_forward,
            nb * nt,
            inputs=[flat_joints, flat_contact, contact_joints, nt],
            outputs=[frame_loss],
            like=joints,
        )
        ctx.save_for_backward(joints, contact, contact_joints)
        return frame_loss.sum() / (nb * (nt - 1))

    @staticmethod
    def backward(ctx, grad_out):
        joints, contact, contact_joints = ctx.saved_tensors
        nb, nt, nj = joints.shape[:3]
        grad_joints = torch.zeros_like(joints)
        grad_contact = torch.zeros_like(contact)
        flat = nb * nt
        launch(
            contact_backward,
            flat,
            inputs=[
                joints.reshape(flat, nj, 3),
                contact.reshape(flat, -1),
                contact_joints,
                nt,
                grad_out.reshape(1).contiguous(),
                1.0 / (nb * (nt - 1)),
            ],
            accumulators=[grad_joints.reshape(flat, nj, 3), grad_contact.reshape(flat, -1)],
            like=joints,
        )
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
            raise InputError(
                f"contact: expected shape (T, C) for joints of shape (T, J, 3), got {tuple(contact.shape)}"
            )
        contact = contact.unsqueeze(0)
    if joints.dim() != 4:
        raise InputError(f"joints: expected shape (T, J, 3) or (B, T, J, 3), got {tuple(joints.shape)}")
    nb, nt, nj = joints.shape[:3]
    if nj == 0:
        raise InputError(f"joints: expected at least one joint, got shape {tuple(joints.shape)}")
    index = contact_index(contact_joints, nj, joints.device)
    nc = index.numel()
    check_tensor("joints", joints, (nb, nt, nj, 3), finite=check_values)
    check_tensor("contact", contact, (nb, nt, nc), finite=check_values)
    check_float_like("contact", contact, joints)
    if nt < 2:
        raise InputError(f"joints: expected at least 2 frames for a velocity, got {nt}")
    if check_values:
        check_range("contact", contact, 0.0, 1.0)
    return _Contact.apply(joints.contiguous(), contact.contiguous(), index)
