"""L2D: confidence-weighted, robust reprojection error of 3D points against 2D keypoints.

For frame n and keypoint k (world point X, world-to-camera R, t; pinhole fx, fy, cx, cy):

    Y = R X + t
    u = fx Y_x / Y_z + cx,   v = fy Y_y / Y_z + cy
    e = (u - u_obs)^2 + (v - v_obs)^2                       [px^2]
    rho(e) = sigma^2 e / (sigma^2 + e)                      (Geman-McClure, as SLAHMR/PACE)
    w = c   if c >= conf_threshold and Y_z >= near,   else 0
    L2D = (1 / N) sum_n sum_k w rho(e)                      (N = number of frames)

Points closer than ``near`` (at or behind the camera) contribute neither value nor gradient:
they are dropped before any division, so nothing is ever inf or NaN, and the gradient of a
kept point is bounded (|d rho / d e| <= 1 and 1/z <= 1/near).

Threads: one per frame, looping over its keypoints, so the camera gradient of a frame is
summed in registers and written once (no atomics, deterministic). The backward is written
by hand: it recomputes the projection (``keypoint_residual``, shared with the forward) and
writes every gradient entry directly. The per-frame parts are ``wp.func``s, shared with the
fused body-loss kernel (``body_losses``).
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
def keypoint_residual(
    points: wp.array2d(dtype=Any),  # (N, K) vec3 world points [m]
    keypoints: wp.array3d(dtype=Any),  # (N, K, 2) observed keypoints [px]
    conf: wp.array2d(dtype=Any),  # (N, K) confidences
    R: Any,  # mat33 frame n's world-to-camera rotation
    t: Any,  # vec3 frame n's world-to-camera translation [m]
    intr: Any,  # mat33 frame n's camera matrix
    sigma: Any,  # Geman-McClure scale [px]
    conf_threshold: Any,
    near: Any,  # near plane [m]
    n: int,  # frame
    k: int,  # keypoint
):
    """Keypoint k of frame n: weight w, camera point Y, pixel residual (ru, rv), rho(e), d rho / d e.

    A dropped keypoint (low confidence, or nearer than ``near``) has w = rho = 0 and is
    never divided by its depth; its other values are placeholders.
    """
    zero = type(sigma)(0.0)
    c = conf[n, k]
    if c < conf_threshold or c <= zero:
        return zero, t, zero, zero, zero, zero
    Y = R * points[n, k] + t
    if Y[2] < near:
        return zero, Y, zero, zero, zero, zero
    ru = intr[0, 0] * Y[0] / Y[2] + intr[0, 2] - keypoints[n, k, 0]
    rv = intr[1, 1] * Y[1] / Y[2] + intr[1, 2] - keypoints[n, k, 1]
    e = ru * ru + rv * rv
    sigma2 = sigma * sigma
    d = sigma2 + e
    # rho(e), and its slope d rho / d e = sigma^4 / (sigma^2 + e)^2
    return c, Y, ru, rv, sigma2 * e / d, sigma2 * sigma2 / (d * d)


@wp.func
def frame_intrinsics(intrinsics: wp.array(dtype=Any), n: int):
    """Frame n's camera matrix: its own from (N,) per-frame matrices, or the (1,) shared one."""
    return intrinsics[wp.min(n, intrinsics.shape[0] - 1)]


@wp.func
def keypoint_camera_grad(ge: Any, Y: Any, ru: Any, rv: Any, fx: Any, fy: Any):
    """dL/dY of a kept keypoint, given ge = dL/de (e = ru^2 + rv^2) and its camera point Y."""
    gu = ge * ru
    gv = ge * rv
    return type(Y)(gu * fx / Y[2], gv * fy / Y[2], -(gu * fx * Y[0] + gv * fy * Y[1]) / (Y[2] * Y[2]))


@wp.func
def reprojection_frame(
    points: wp.array2d(dtype=Any),  # (N, K) vec3 world points [m]
    rot: wp.array(dtype=Any),  # (N,) mat33 world-to-camera rotations
    trans: wp.array(dtype=Any),  # (N,) vec3 world-to-camera translations [m]
    intrinsics: wp.array(dtype=Any),  # (N,) per-frame or (1,) shared mat33 camera matrices
    keypoints: wp.array3d(dtype=Any),  # (N, K, 2) observed keypoints [px]
    conf: wp.array2d(dtype=Any),  # (N, K) confidences
    sigma: Any,  # Geman-McClure scale [px]
    conf_threshold: Any,
    near: Any,  # near plane [m]
    n: int,  # frame
):
    """Sum over frame n's keypoints of w rho(e)."""
    R = rot[n]
    t = trans[n]
    intr = frame_intrinsics(intrinsics, n)
    total = type(sigma)(0.0)
    for k in range(points.shape[1]):
        w, Y, ru, rv, rho, slope = keypoint_residual(
            points, keypoints, conf, R, t, intr, sigma, conf_threshold, near, n, k
        )
        total += w * rho
    return total


@wp.func
def reprojection_frame_grad(
    points: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints: wp.array3d(dtype=Any),  # (N, K, 2)
    conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    n: int,  # frame
    g: Any,  # upstream gradient of frame n's sum
    # outputs, added to (this frame's entries belong to the calling thread alone)
    grad_points: wp.array2d(dtype=Any),  # (N, K) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
    grad_trans: wp.array(dtype=Any),  # (N,) vec3
):
    """Add the gradient of ``g * reprojection_frame(...)`` to frame n's points and camera."""
    zero = type(sigma)(0.0)
    two = type(sigma)(2.0)
    R = rot[n]
    t = trans[n]
    intr = frame_intrinsics(intrinsics, n)
    fx = intr[0, 0]
    fy = intr[1, 1]
    Rt = wp.transpose(R)
    # camera gradients, summed over the frame's keypoints in registers
    gR = type(R)()
    gt = type(t)()
    for k in range(points.shape[1]):
        w, Y, ru, rv, rho, slope = keypoint_residual(
            points, keypoints, conf, R, t, intr, sigma, conf_threshold, near, n, k
        )
        if w == zero:
            continue
        gY = keypoint_camera_grad(g * w * slope * two, Y, ru, rv, fx, fy)
        # R^T gY for the point, gY X^T for the rotation, gY for the translation
        grad_points[n, k] = grad_points[n, k] + Rt * gY
        gR = gR + wp.outer(gY, points[n, k])
        gt = gt + gY
    grad_rot[n] = grad_rot[n] + gR
    grad_trans[n] = grad_trans[n] + gt


@wp.kernel
def reprojection_forward(
    points: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints: wp.array3d(dtype=Any),  # (N, K, 2)
    conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    # outputs
    frame_loss: wp.array(dtype=Any),  # (N,)
):
    """Each frame's L2D sum over keypoints (Geman-McClure of the reprojection error); a thread per frame."""
    n = wp.tid()
    frame_loss[n] = reprojection_frame(points, rot, trans, intrinsics, keypoints, conf, sigma, conf_threshold, near, n)


@wp.kernel
def reprojection_backward(
    points: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints: wp.array3d(dtype=Any),  # (N, K, 2)
    conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    grad_out: wp.array(dtype=Any),  # (1,) upstream gradient of the loss
    inv_frames: Any,  # 1 / N
    # accumulators, zero on entry
    grad_points: wp.array2d(dtype=Any),  # (N, K) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
    grad_trans: wp.array(dtype=Any),  # (N,) vec3
):
    """L2D's gradients for points and cameras; a thread per frame, writing only its own rows."""
    n = wp.tid()
    g = grad_out[0] * inv_frames
    reprojection_frame_grad(
        points,
        rot,
        trans,
        intrinsics,
        keypoints,
        conf,
        sigma,
        conf_threshold,
        near,
        n,
        g,
        grad_points,
        grad_rot,
        grad_trans,
    )


_CAMERA_KINDS = dict(rot="m", trans="v", intrinsics="m")
element_kinds(reprojection_forward, points="v", **_CAMERA_KINDS)
element_kinds(reprojection_backward, points="v", grad_points="v", grad_rot="m", grad_trans="v", **_CAMERA_KINDS)


class _Reprojection(torch.autograd.Function):
    """Bridge: one forward launch (per-frame sums, then torch.sum) and one backward launch."""

    @staticmethod
    def forward(ctx, points, rot, trans, intrinsics, keypoints, conf, sigma, conf_threshold, near):
        n = points.shape[0]
        frame_loss = torch.empty(n, dtype=points.dtype, device=points.device)
        launch(
            reprojection_forward,
            n,
            inputs=[points, rot, trans, intrinsics, keypoints, conf, sigma, conf_threshold, near],
            outputs=[frame_loss],
            like=points,
        )
        ctx.save_for_backward(points, rot, trans, intrinsics, keypoints, conf)
        ctx.params = (sigma, conf_threshold, near)
        return frame_loss.sum() / n

    @staticmethod
    def backward(ctx, grad_out):
        points, rot, trans, intrinsics, keypoints, conf = ctx.saved_tensors
        n = points.shape[0]
        grad_points = torch.zeros_like(points)
        grad_rot = torch.zeros_like(rot)
        grad_trans = torch.zeros_like(trans)
        launch(
            reprojection_backward,
            n,
            inputs=[
                points,
                rot,
                trans,
                intrinsics,
                keypoints,
                conf,
                *ctx.params,
                grad_out.reshape(1).contiguous(),
                1.0 / n,
            ],
            accumulators=[grad_points, grad_rot, grad_trans],
            like=points,
        )
        return grad_points, grad_rot, grad_trans, None, None, None, None, None, None


def camera_matrices(K: torch.Tensor, frames: tuple[int, ...], *, finite: bool = True) -> torch.Tensor:
    """K as the kernels read it: (1, 3, 3) when shared, (N, 3, 3) per frame (a view, no copy)."""
    if K.dim() == 2:
        check_tensor("K", K, (3, 3), finite=finite)
        return K.detach().unsqueeze(0).contiguous()
    check_tensor("K", K, (*frames, 3, 3), finite=finite)
    return K.detach().reshape(math.prod(frames), 3, 3).contiguous()


def reprojection_loss(
    points_world: torch.Tensor,
    R_w2c: torch.Tensor,
    t_w2c: torch.Tensor,
    K: torch.Tensor,
    keypoints2d: torch.Tensor,
    conf: torch.Tensor,
    *,
    sigma: float = 100.0,
    conf_threshold: float = 0.3,
    near: float = 0.05,
    check_values: bool = True,
) -> torch.Tensor:
    """L2D, averaged over frames (formula in the module docstring).

    Frame dimensions ``F`` may be ``(T,)`` or ``(B, T)`` (windows); they are flattened.

    Args:
        points_world: (*F, K, 3) world points [m] (joints and/or vertex keypoints).
        R_w2c: (*F, 3, 3) world-to-camera rotations (OpenCV camera: x right, y down, z forward).
        t_w2c: (*F, 3) world-to-camera translations [m].
        K: (3, 3) shared or (*F, 3, 3) per-frame intrinsics (zero skew: fx, fy, cx, cy are
            read); not differentiated.
        keypoints2d: (*F, K, 2) observed keypoints [px]; a constant.
        conf: (*F, K) confidences >= 0; below ``conf_threshold`` a keypoint is ignored.
        sigma: Geman-McClure scale [px]; residuals much larger than sigma cost about sigma^2.
        conf_threshold: confidences below this give zero weight (the paper's 0.3).
        near: points with camera depth below this [m] are ignored (at or behind the camera).
        check_values: also check finiteness and ranges (a device sync on CUDA); shapes,
            dtypes and devices are always checked.

    Returns:
        Scalar loss [px^2 per frame], differentiable w.r.t. points, R_w2c and t_w2c.
    """
    if points_world.dim() < 3:
        raise InputError(f"points_world: expected shape (*F, K, 3), got {tuple(points_world.shape)}")
    frames = tuple(points_world.shape[:-2])
    nk = points_world.shape[-2]
    check_tensor("points_world", points_world, (*frames, nk, 3), finite=check_values)
    check_tensor("R_w2c", R_w2c, (*frames, 3, 3), finite=check_values)
    check_tensor("t_w2c", t_w2c, (*frames, 3), finite=check_values)
    check_tensor("keypoints2d", keypoints2d, (*frames, nk, 2), finite=check_values)
    check_tensor("conf", conf, (*frames, nk), finite=check_values)
    for name, x in (("R_w2c", R_w2c), ("t_w2c", t_w2c), ("K", K), ("keypoints2d", keypoints2d), ("conf", conf)):
        check_float_like(name, x, points_world)
    if sigma <= 0 or near <= 0:
        raise InputError(f"sigma and near: expected positive values, got sigma={sigma}, near={near}")
    n = math.prod(frames)
    if n == 0:
        raise InputError(f"points_world: expected at least one frame, got shape {tuple(points_world.shape)}")
    if check_values:
        check_range("conf", conf, 0.0, float("inf"))
    intr = camera_matrices(K, frames, finite=check_values)
    return _Reprojection.apply(
        points_world.reshape(n, nk, 3).contiguous(),
        R_w2c.reshape(n, 3, 3).contiguous(),
        t_w2c.reshape(n, 3).contiguous(),
        intr,
        keypoints2d.reshape(n, nk, 2).detach().contiguous(),
        conf.reshape(n, nk).detach().contiguous(),
        float(sigma),
        float(conf_threshold),
        float(near),
    )
