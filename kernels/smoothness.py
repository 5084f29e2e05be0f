"""Lsmooth: temporal smoothness as squared second differences (accelerations) of any trajectory.

For window b, frame t and features x (joints flattened to J*3 values, or a camera's
rotation entries and centre; the fused ``body_losses`` reads the joints as J vec3s, the same
sum):

    a_t = x_{t+1} - 2 x_t + x_{t-1}                        (1 <= t <= T-2)
    Lsmooth = 1 / (B (T - 2)) sum_b sum_t |a_t|^2

Threads: one per (window, frame), windows flattened into frames; the backward gathers the
three accelerations x_t takes part in (d/dx_t = 2 (a_{t-1} - 2 a_t + a_{t+1})), so there are
no atomics. The per-frame parts are ``wp.func``s, shared with ``body_losses``.
"""

from __future__ import annotations

from typing import Any

import torch
import warp as wp

from coin_warp.kernels.launching import check_float_like, launch
from coin_warp.validate import InputError, check_tensor

# Every backward here is hand-written: don't compile Warp's adjoints.
wp.set_module_options({"enable_backward": False})


@wp.func
def acceleration(x: wp.array2d(dtype=Any), n: int, t: int, window: int, a: int):
    """a_t of feature a at flattened frame n (frame t of its window), zero outside 1..T-2."""
    if t >= 1 and t + 1 < window:
        here = x[n, a]
        return x[n + 1, a] - (here + here) + x[n - 1, a]  # here + here = 2 x_t, exactly
    return type(x[0, 0])(0.0)  # frame 0 is always there; only its type is used


@wp.func
def norm2(a: wp.Float):
    """|a|^2 of a scalar feature."""
    return a * a


@wp.func
def norm2(a: wp.types.vector(length=3, dtype=wp.Float)):  # noqa: F811  (a Warp overload of the above)
    """|a|^2 of a vec3 feature (the body's joints)."""
    return wp.dot(a, a)


@wp.func
def smoothness_frame(
    x: wp.array2d(dtype=Any),  # (B*T, A) features (scalars, or vec3 joints), windows flattened; A >= 1
    n: int,  # flattened frame b*T + t
    t: int,  # frame within its window
    window: int,  # T
):
    """|a_t|^2 over all features of frame n."""
    total = norm2(acceleration(x, n, t, window, 0))
    for a in range(1, x.shape[1]):
        total += norm2(acceleration(x, n, t, window, a))
    return total


@wp.func
def accel_grad(x: wp.array2d(dtype=Any), n: int, t: int, window: int, a: int):
    """a_{t-1} - 2 a_t + a_{t+1} of feature a: d(sum |a|^2)/dx_t is twice it."""
    # the three accelerations touching x_t; acceleration is zero where one does not exist
    cur = acceleration(x, n, t, window, a)
    return acceleration(x, n - 1, t - 1, window, a) - (cur + cur) + acceleration(x, n + 1, t + 1, window, a)


@wp.func
def smoothness_frame_grad(
    x: wp.array2d(dtype=Any),  # (B*T, A) scalars or vec3
    n: int,
    t: int,
    window: int,
    g: Any,  # upstream gradient of every frame's term
    # outputs, added to (frame n's entries belong to the calling thread alone)
    grad_x: wp.array2d(dtype=Any),  # (B*T, A), like x
):
    """Add d/dx_t = 2 g (a_{t-1} - 2 a_t + a_{t+1}) for frame n, gathered (no atomics)."""
    two_g = type(g)(2.0) * g
    for a in range(x.shape[1]):
        grad_x[n, a] = grad_x[n, a] + two_g * accel_grad(x, n, t, window, a)


@wp.kernel
def smoothness_forward(
    x: wp.array2d(dtype=Any),  # (B*T, A) scalar features
    window: int,  # T
    # outputs
    frame_loss: wp.array(dtype=Any),  # (B*T,)
):
    """Each frame's squared acceleration; a thread per frame."""
    n = wp.tid()
    frame_loss[n] = smoothness_frame(x, n, n % window, window)


@wp.kernel
def smoothness_backward(
    x: wp.array2d(dtype=Any),  # (B*T, A)
    window: int,
    grad_out: wp.array(dtype=Any),  # (1,) upstream gradient of the loss
    inv_frames: Any,  # 1 / (B (T-2))
    # accumulators, zero on entry
    grad_x: wp.array2d(dtype=Any),  # (B*T, A)
):
    """Lsmooth's gradient; a thread per frame, gathering the three accelerations its frame is in."""
    n = wp.tid()
    smoothness_frame_grad(x, n, n % window, window, grad_out[0] * inv_frames, grad_x)


# Lsmooth as a PyTorch custom operator (torch.library), so torch.compile traces it without a
# graph break (the fitter's camera smoothness in stage 3 runs it); same launches eagerly.
@torch.library.custom_op("coin_warp::smoothness", mutates_args=())
def smoothness_op(x: torch.Tensor) -> torch.Tensor:
    """Lsmooth of (B, T, A) windows: one forward launch (per-frame terms), then torch.sum."""
    nb, nt, nd = x.shape
    frame_loss = torch.empty(nb * nt, dtype=x.dtype, device=x.device)
    launch(smoothness_forward, nb * nt, inputs=[x.reshape(nb * nt, nd), nt], outputs=[frame_loss], like=x)
    return frame_loss.sum() / (nb * (nt - 2))


@smoothness_op.register_fake
def _(x):
    return x.new_empty(())


@torch.library.custom_op("coin_warp::smoothness_backward", mutates_args=())
def smoothness_backward_op(x: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """The (B, T, A) gradient of Lsmooth for the scalar upstream ``grad_out``."""
    nb, nt, nd = x.shape
    grad_x = torch.zeros_like(x)
    launch(
        smoothness_backward,
        nb * nt,
        inputs=[x.reshape(nb * nt, nd), nt, grad_out.reshape(1).contiguous(), 1.0 / (nb * (nt - 2))],
        accumulators=[grad_x.reshape(nb * nt, nd)],
        like=x,
    )
    return grad_x


@smoothness_backward_op.register_fake
def _(x, grad_out):
    return torch.empty_like(x)


def _setup_smoothness(ctx, inputs, output) -> None:
    ctx.save_for_backward(inputs[0])


def _smoothness_grad(ctx, grad_out):
    (x,) = ctx.saved_tensors
    return smoothness_backward_op(x, grad_out)


smoothness_op.register_autograd(_smoothness_grad, setup_context=_setup_smoothness)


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
    if flat.shape[2] == 0:
        raise InputError(f"x: expected at least one feature per frame, got shape {tuple(x.shape)}")
    return smoothness_op(flat.contiguous())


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
