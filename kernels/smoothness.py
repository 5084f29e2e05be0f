"""Lsmooth: temporal smoothness as squared second differences (accelerations) of any trajectory.

For window b, frame t and features x (joints flattened to J*3 values, or a camera's
rotation entries and centre):

    a_t = x_{t+1} - 2 x_t + x_{t-1}                        (1 <= t <= T-2)
    Lsmooth = 1 / (B (T - 2)) sum_b sum_t |a_t|^2

Threads: one per (window, frame) forward; one per (window, frame, feature) backward, which
gathers the three accelerations x_t takes part in (d/dx_t = 2 (a_{t-1} - 2 a_t + a_{t+1})),
so there are no atomics.
"""
from __future__ import annotations

from typing import Any

import torch
import warp as wp

from coin_warp.kernels.launching import check_float_like, launch
from coin_warp.validate import InputError, check_tensor


@wp.func
def _accel(x: wp.array3d(dtype=Any), b: int, t: int, d: int):
    """a_t for feature d, zero outside 1 <= t <= T-2."""
    a = type(x[b, 0, d])(0.0)
    if t >= 1 and t + 1 < x.shape[1]:
        a = x[b, t + 1, d] - type(a)(2.0) * x[b, t, d] + x[b, t - 1, d]
    return a


@wp.kernel
def smoothness_forward(
    x: wp.array3d(dtype=Any),  # (B, T, D) features
    # outputs
    frame_loss: wp.array2d(dtype=Any),  # (B, T) |a_t|^2 (zero on the first and last frame)
):
    b, t = wp.tid()
    total = type(frame_loss[b, t])(0.0)
    for d in range(x.shape[2]):
        a = _accel(x, b, t, d)
        total += a * a
    frame_loss[b, t] = total


@wp.kernel
def smoothness_backward(
    x: wp.array3d(dtype=Any),  # (B, T, D)
    scale: wp.array(dtype=Any),  # (1,) upstream gradient times 1/(B (T-2))
    # outputs
    grad_x: wp.array3d(dtype=Any),  # (B, T, D)
):
    b, t, d = wp.tid()
    g = scale[0]
    two = type(g)(2.0)
    grad_x[b, t, d] = two * g * (_accel(x, b, t - 1, d) - two * _accel(x, b, t, d) + _accel(x, b, t + 1, d))


class _Smoothness(torch.autograd.Function):
    """Bridge: one forward launch (per-frame terms, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, x):
        nb, nt, _ = x.shape
        frame_loss = torch.empty(nb, nt, dtype=x.dtype, device=x.device)
        launch(smoothness_forward, (nb, nt), [x, frame_loss], x)
        ctx.save_for_backward(x)
        return frame_loss.sum() / (nb * (nt - 2))

    @staticmethod
    def backward(ctx, grad_out):
        (x,) = ctx.saved_tensors
        nb, nt, nd = x.shape
        scale = (grad_out / (nb * (nt - 2))).reshape(1).to(x.dtype).contiguous()
        grad_x = torch.empty_like(x)
        launch(smoothness_backward, (nb, nt, nd), [x, scale, grad_x], x)
        return grad_x


def smoothness_loss(x: torch.Tensor, *, batched: bool = False, check_values: bool = True) -> torch.Tensor:
    """Lsmooth of a trajectory, averaged over the frames that have an acceleration.

    Args:
        x: (T, ...) one trajectory, or (B, T, ...) windows when ``batched``: e.g. (B, T, 24, 3)
            joints [m]; the trailing dimensions are flattened into features. T >= 3.
        batched: whether the first dimension indexes windows.
        check_values: also check finiteness (a device sync on CUDA).

    Returns:
        Scalar loss [units of x squared per frame].
    """
    if not isinstance(x, torch.Tensor):
        raise InputError(f"x: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < (2 if batched else 1):
        raise InputError(f"x: expected shape {'(B, T, ...)' if batched else '(T, ...)'}, got {tuple(x.shape)}")
    check_tensor("x", x, tuple(x.shape), finite=check_values)
    check_float_like("x", x, x)
    flat = x.reshape(x.shape[0], x.shape[1], -1) if batched else x.reshape(1, x.shape[0], -1)
    if flat.shape[1] < 3:
        raise InputError(f"x: expected at least 3 frames for an acceleration, got {flat.shape[1]}")
    return _Smoothness.apply(flat.contiguous())


def camera_smoothness_loss(
    R_c2w: torch.Tensor, t_c2w: torch.Tensor, *, rotation_weight: float = 1.0, check_values: bool = True
) -> torch.Tensor:
    """Lsmooth of a camera trajectory: accelerations of the camera centre and rotation entries.

    Args:
        R_c2w: (T, 3, 3) or (B, T, 3, 3) camera-to-world rotations.
        t_c2w: (T, 3) or (B, T, 3) camera centres in the world [m].
        rotation_weight: weight of the 9 rotation entries against the centre [m] (unitless).
        check_values: also check finiteness (a device sync on CUDA).

    Returns:
        Scalar loss: sum over frames of |a_centre|^2 + rotation_weight^2 |a_R|_F^2, per frame.
    """
    if R_c2w.dim() not in (3, 4):
        raise InputError(f"R_c2w: expected shape (T, 3, 3) or (B, T, 3, 3), got {tuple(R_c2w.shape)}")
    batched = R_c2w.dim() == 4
    lead = tuple(R_c2w.shape[:-2])
    check_tensor("R_c2w", R_c2w, (*lead, 3, 3), finite=False)
    check_tensor("t_c2w", t_c2w, (*lead, 3), finite=False)
    features = torch.cat([rotation_weight * R_c2w.reshape(*lead, 9), t_c2w], dim=-1)
    return smoothness_loss(features, batched=batched, check_values=check_values)
