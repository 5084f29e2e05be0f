"""All four body data terms in one fused kernel pair: L2D, L3D, Lcontact and Lsmooth (joints).

Each term's math is the ``wp.func`` of its own module (``reprojection``, ``joints3d``,
``contact``, ``smoothness``); this module only runs them together, so a fitting step pays
one forward and one backward launch for the whole body objective instead of eight (the
launches, not the arithmetic, dominate on a GPU at these sizes).  Two thread layouts
(``STRATEGIES``): a thread per frame (the CPU's), and a block of threads per frame whose
sums are block reductions (CUDA's).  The terms come back as a (4,) vector, in
``BODY_TERMS`` order, each normalised like its standalone function, so

    values = body_losses(...)
    loss = (weights * values).sum()

gives the weighted objective, and autograd hands the backward kernel each term's own
upstream gradient. In L3D the estimate's root-relative joints are rotated into the camera
by ``R_w2c`` (the detector's 3D joints are camera-space).
"""

from __future__ import annotations

from typing import Any

import torch
import warp as wp

from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.kernels.contact import contact_frame, contact_frame_grad, contact_index, contact_label_grad, joint_step
from coin_warp.kernels.joints3d import joint_residual, joints3d_frame, joints3d_frame_grad
from coin_warp.kernels.launching import check_float_like, element_kinds, launch
from coin_warp.kernels.reprojection import (
    camera_matrices,
    frame_intrinsics,
    keypoint_camera_grad,
    keypoint_residual,
    reprojection_frame,
    reprojection_frame_grad,
)
from coin_warp.kernels.smoothness import accel_grad, acceleration, norm2, smoothness_frame, smoothness_frame_grad
from coin_warp.validate import InputError, check_range, check_tensor

# Every backward here is hand-written: don't compile Warp's adjoints.
wp.set_module_options({"enable_backward": False})

BODY_TERMS = ("2d", "3d", "contact", "smooth")
# Thread layouts of the fused pair: "per_frame" (a thread walks a frame's keypoints and
# joints) and "tiled" (a block of threads per frame, a thread per keypoint/joint, their sums
# reduced in shared memory; see the tiled kernels); bench losses reports both.
STRATEGIES = ("per_frame", "tiled")
# Threads per block of the tiled pair on CUDA: the forward strides over (frame, lane) items;
# the backward gives each frame one warp of 32 lanes (SMPL's 24 joints; more lanes loop).
TILED_FORWARD_BLOCK = 256
TILED_BACKWARD_BLOCK = 32


def default_strategy(device: torch.device) -> str:
    """The layout ``body_losses`` uses when none is named, by device (see STRATEGIES).

    Measured on an H100 (docs/bench/losses-cuda-h100.json), T = 1024 in 8 windows, forward +
    backward replayed as a CUDA graph: tiled 0.019 ms, per-frame 0.093 ms (and an earlier
    thread-per-lane layout with atomics, since removed, 0.042 ms); eager, all are host-bound
    at ~0.7 ms.  On the CPU, where Warp runs a kernel on one thread, per-frame does the
    least work (1.0 against 1.35 ms for tiled's one-thread blocks, 2-core machine).
    """
    return "tiled" if device.type == "cuda" else "per_frame"


@wp.kernel
def body_losses_forward(
    keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3 points matched to the 2D keypoints [m]
    rot: wp.array(dtype=Any),  # (N,) mat33 world-to-camera rotations
    trans: wp.array(dtype=Any),  # (N,) vec3 world-to-camera translations [m]
    intrinsics: wp.array(dtype=Any),  # (N,) per-frame or (1,) shared mat33 camera matrices
    keypoints2d: wp.array3d(dtype=Any),  # (N, K, 2) [px]
    keypoints_conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 world joints [m]
    joints3d: wp.array2d(dtype=Any),  # (N, J) vec3 detected camera-space joints [m]
    joints3d_conf: wp.array2d(dtype=Any),  # (N, J)
    root: int,
    contact: wp.array2d(dtype=Any),  # (N, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,  # T: frames are windows flattened, n = b*T + t
    inv_frames: Any,  # 1 / (B T)
    inv_pairs: Any,  # 1 / (B (T-1))
    inv_accels: Any,  # 1 / (B (T-2))
    # outputs
    frame_terms: wp.array2d(dtype=Any),  # (N, 4) each frame's normalised share of each term
):
    """Each frame's normalised share of (L2D, L3D, Lcontact, Lsmooth); a thread per frame."""
    n = wp.tid()
    t = n % window
    frame_terms[n, 0] = inv_frames * reprojection_frame(
        keypoints_world, rot, trans, intrinsics, keypoints2d, keypoints_conf, sigma, conf_threshold, near, n
    )
    frame_terms[n, 1] = inv_frames * joints3d_frame(joints, joints3d, joints3d_conf, rot, root, n)
    frame_terms[n, 2] = inv_pairs * contact_frame(joints, contact, contact_joints, n, t, window)
    frame_terms[n, 3] = inv_accels * smoothness_frame(joints, n, t, window)


@wp.kernel
def body_losses_backward(
    keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints2d: wp.array3d(dtype=Any),  # (N, K, 2)
    keypoints_conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d_conf: wp.array2d(dtype=Any),  # (N, J)
    root: int,
    contact: wp.array2d(dtype=Any),  # (N, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,
    inv_frames: Any,
    inv_pairs: Any,
    inv_accels: Any,
    grad_out: wp.array(dtype=Any),  # (4,) upstream gradient of each term
    # accumulators, zero on entry
    grad_keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
    grad_trans: wp.array(dtype=Any),  # (N,) vec3
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_contact: wp.array2d(dtype=Any),  # (N, C)
):
    """The four terms' gradients, each frame's thread adding its own rows (no atomics)."""
    n = wp.tid()
    t = n % window
    reprojection_frame_grad(
        keypoints_world,
        rot,
        trans,
        intrinsics,
        keypoints2d,
        keypoints_conf,
        sigma,
        conf_threshold,
        near,
        n,
        grad_out[0] * inv_frames,
        grad_keypoints_world,
        grad_rot,
        grad_trans,
    )
    joints3d_frame_grad(joints, joints3d, joints3d_conf, rot, root, n, grad_out[1] * inv_frames, grad_joints, grad_rot)
    contact_frame_grad(
        joints, contact, contact_joints, n, t, window, grad_out[2] * inv_pairs, grad_joints, grad_contact
    )
    smoothness_frame_grad(joints, n, t, window, grad_out[3] * inv_accels, grad_joints)


# ---------------------------------------------------------------- one (frame, lane) at a time
# Lane l of frame n is keypoint l (L2D) and joint l (L3D, contact, smoothness).  The per-frame
# kernels above run N threads that each loop over the frame: on a GPU at T = 1024 that is a
# few thousand latency-bound threads; the tiled kernels below run N x max(K, J).


@wp.func
def contact_label_of(contact_joints: wp.array(dtype=wp.int32), j: int):
    """The contact label on joint j, or -1."""
    label = int(-1)
    for k in range(contact_joints.shape[0]):
        if contact_joints[k] == j:
            label = k
    return label


@wp.func
def lane_terms(
    keypoints_world: wp.array2d(dtype=Any),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    intrinsics: wp.array(dtype=Any),
    keypoints2d: wp.array3d(dtype=Any),
    keypoints_conf: wp.array2d(dtype=Any),
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),
    joints3d: wp.array2d(dtype=Any),
    joints3d_conf: wp.array2d(dtype=Any),
    root: int,
    contact: wp.array2d(dtype=Any),
    contact_joints: wp.array(dtype=wp.int32),
    window: int,
    n: int,
    lane: int,
):
    """Lane ``lane`` of frame n's unnormalised share of (L2D, L3D, Lcontact, Lsmooth)."""
    t = n % window
    zero = type(sigma)(0.0)
    v2d = zero
    if lane < keypoints_world.shape[1]:
        intr = frame_intrinsics(intrinsics, n)
        w, Y, ru, rv, rho, slope = keypoint_residual(
            keypoints_world, keypoints2d, keypoints_conf, rot[n], trans[n], intr, sigma, conf_threshold, near, n, lane
        )
        v2d = w * rho
    v3d = zero
    vc = zero
    vs = zero
    if lane < joints.shape[1]:
        o, d = joint_residual(joints, joints3d, rot[n], root, n, lane)
        v3d = joints3d_conf[n, lane] * wp.dot(d, d)
        vs = norm2(acceleration(joints, n, t, window, lane))
        k = contact_label_of(contact_joints, lane)
        if k >= 0 and t + 1 < window:
            step = joint_step(joints, n, lane)
            vc = contact[n, k] * contact[n + 1, k] * wp.dot(step, step)
    return v2d, v3d, vc, vs


@wp.func
def lane_grad(
    keypoints_world: wp.array2d(dtype=Any),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    intrinsics: wp.array(dtype=Any),
    keypoints2d: wp.array3d(dtype=Any),
    keypoints_conf: wp.array2d(dtype=Any),
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),
    joints3d: wp.array2d(dtype=Any),
    joints3d_conf: wp.array2d(dtype=Any),
    root: int,
    contact: wp.array2d(dtype=Any),
    contact_joints: wp.array(dtype=wp.int32),
    window: int,
    inv_frames: Any,
    inv_pairs: Any,
    inv_accels: Any,
    grad_out: wp.array(dtype=Any),
    shared_points: int,
    n: int,
    lane: int,
    grad_keypoints_world: wp.array2d(dtype=Any),
    grad_contact: wp.array2d(dtype=Any),
):
    """Lane ``lane`` of frame n's gradients.

    Writes its own keypoint's and contact label's gradients; returns (its joint's gradient,
    save the root's share of L3D; that share R^T dL3D/d(offset) of this joint, which the root
    joint takes with a minus; its parts of the frame's camera gradients dR and dt).
    """
    t = n % window
    two = type(sigma)(2.0)
    R = rot[n]
    Rt = wp.transpose(R)
    gR = type(R)()
    gt = type(trans[n])()
    g_point = type(trans[n])()
    g_joint = type(trans[n])()
    g_offset = type(trans[n])()
    if lane < keypoints_world.shape[1]:
        intr = frame_intrinsics(intrinsics, n)
        w, Y, ru, rv, rho, slope = keypoint_residual(
            keypoints_world, keypoints2d, keypoints_conf, R, trans[n], intr, sigma, conf_threshold, near, n, lane
        )
        if w != type(sigma)(0.0):
            gY = keypoint_camera_grad((grad_out[0] * inv_frames) * w * slope * two, Y, ru, rv, intr[0, 0], intr[1, 1])
            g_point = Rt * gY
            gR = gR + wp.outer(gY, keypoints_world[n, lane])
            gt = gt + gY
        if shared_points == 0:
            grad_keypoints_world[n, lane] = g_point
    if lane < joints.shape[1]:
        if shared_points != 0:
            g_joint = g_point
        o, d = joint_residual(joints, joints3d, R, root, n, lane)
        gd = (two * grad_out[1] * inv_frames * joints3d_conf[n, lane]) * d
        g_offset = Rt * gd
        g_joint = g_joint + g_offset
        gR = gR + wp.outer(gd, o)
        k = contact_label_of(contact_joints, lane)
        if k >= 0:
            gc = grad_out[2] * inv_pairs
            dc, dx = contact_label_grad(joints, contact, n, t, window, k, lane)
            grad_contact[n, k] = gc * dc
            g_joint = g_joint + (two * gc) * dx
        g_joint = g_joint + (two * grad_out[3] * inv_accels) * accel_grad(joints, n, t, window, lane)
    return g_joint, g_offset, gR, gt


# ---------------------------------------------------------------- a thread block per frame
# Launched tiled (Warp's block-cooperative kernels).  On CUDA a frame's lanes are the
# threads of one block, and the sums over them (the camera's gradients, the root's L3D
# share, the terms) are block reductions in shared memory: no atomics on a frame's camera,
# no zero-filled gradient buffers (every gradient element is written exactly once), and the
# terms come out already summed.  On the CPU a block is one thread, which loops over its
# frame's lanes: the per-frame layout, from the same code.


@wp.kernel
def body_losses_tiled_forward(
    keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints2d: wp.array3d(dtype=Any),  # (N, K, 2)
    keypoints_conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d_conf: wp.array2d(dtype=Any),  # (N, J)
    root: int,
    contact: wp.array2d(dtype=Any),  # (N, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,
    inv_frames: Any,
    inv_pairs: Any,
    inv_accels: Any,
    lanes: int,  # max(K, J)
    blocks: int,  # the launch's block count (a grid-stride loop covers N x lanes)
    # accumulators, zero on entry
    terms: wp.array(dtype=Any),  # (4,) the normalised terms
):
    """The four summed terms, a block of threads per group of (frame, lane) items, reduced per block."""
    b, i = wp.tid()
    threads = blocks * wp.block_dim()
    zero = type(sigma)(0.0)
    s2d = zero
    s3d = zero
    sc = zero
    ss = zero
    for item in range(b * wp.block_dim() + i, keypoints_world.shape[0] * lanes, threads):
        n = item // lanes
        v2d, v3d, vc, vs = lane_terms(
            keypoints_world,
            rot,
            trans,
            intrinsics,
            keypoints2d,
            keypoints_conf,
            sigma,
            conf_threshold,
            near,
            joints,
            joints3d,
            joints3d_conf,
            root,
            contact,
            contact_joints,
            window,
            n,
            item - n * lanes,
        )
        s2d = s2d + v2d
        s3d = s3d + v3d
        sc = sc + vc
        ss = ss + vs
    total = wp.tile_sum(
        wp.tile(wp.vector(inv_frames * s2d, inv_frames * s3d, inv_pairs * sc, inv_accels * ss), preserve_type=True)
    )
    if i == 0:
        block_sum = total[0]
        for k in range(4):
            wp.atomic_add(terms, k, block_sum[k])


@wp.kernel
def body_losses_tiled_backward(
    keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3
    rot: wp.array(dtype=Any),  # (N,) mat33
    trans: wp.array(dtype=Any),  # (N,) vec3
    intrinsics: wp.array(dtype=Any),  # (N or 1,) mat33
    keypoints2d: wp.array3d(dtype=Any),  # (N, K, 2)
    keypoints_conf: wp.array2d(dtype=Any),  # (N, K)
    sigma: Any,
    conf_threshold: Any,
    near: Any,
    joints: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d: wp.array2d(dtype=Any),  # (N, J) vec3
    joints3d_conf: wp.array2d(dtype=Any),  # (N, J)
    root: int,
    contact: wp.array2d(dtype=Any),  # (N, C)
    contact_joints: wp.array(dtype=wp.int32),  # (C,)
    window: int,
    inv_frames: Any,
    inv_pairs: Any,
    inv_accels: Any,
    grad_out: wp.array(dtype=Any),  # (4,)
    shared_points: int,  # 1: the keypoints are the joints (K = J; one gradient buffer)
    lanes: int,  # max(K, J)
    # outputs: every element written once (no zero fill needed)
    grad_keypoints_world: wp.array2d(dtype=Any),  # (N, K) vec3
    grad_rot: wp.array(dtype=Any),  # (N,) mat33
    grad_trans: wp.array(dtype=Any),  # (N,) vec3
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_contact: wp.array2d(dtype=Any),  # (N, C)
):
    """The four terms' gradients, a block of threads per frame, its camera sums reduced in shared memory."""
    n, i = wp.tid()
    gR = type(rot[n])()
    gt = type(trans[n])()
    g_offsets = type(trans[n])()
    g_root = type(trans[n])()
    for lane in range(i, lanes, wp.block_dim()):
        g_joint, g_offset, g_rot, g_trans = lane_grad(
            keypoints_world,
            rot,
            trans,
            intrinsics,
            keypoints2d,
            keypoints_conf,
            sigma,
            conf_threshold,
            near,
            joints,
            joints3d,
            joints3d_conf,
            root,
            contact,
            contact_joints,
            window,
            inv_frames,
            inv_pairs,
            inv_accels,
            grad_out,
            shared_points,
            n,
            lane,
            grad_keypoints_world,
            grad_contact,
        )
        gR = gR + g_rot
        gt = gt + g_trans
        g_offsets = g_offsets + g_offset
        if lane == root:
            g_root = g_joint  # written below, once the frame's offsets are summed
        elif lane < joints.shape[1]:
            grad_joints[n, lane] = g_joint
    sum_rot = wp.tile_sum(wp.tile(gR, preserve_type=True))
    sum_trans = wp.tile_sum(wp.tile(gt, preserve_type=True))
    sum_offsets = wp.tile_sum(wp.tile(g_offsets, preserve_type=True))
    if i == 0:
        grad_rot[n] = sum_rot[0]
        grad_trans[n] = sum_trans[0]
    if i == root % wp.block_dim():
        grad_joints[n, root] = g_root - sum_offsets[0]


_KINDS = dict(keypoints_world="v", rot="m", trans="v", intrinsics="m", joints="v", joints3d="v")
_GRAD_KINDS = dict(grad_keypoints_world="v", grad_rot="m", grad_trans="v", grad_joints="v")
for _kernel in (body_losses_forward, body_losses_tiled_forward):
    element_kinds(_kernel, **_KINDS)
for _kernel in (body_losses_backward, body_losses_tiled_backward):
    element_kinds(_kernel, **_GRAD_KINDS, **_KINDS)


# The fused pair as PyTorch custom operators (torch.library): the dispatcher sees one opaque
# op with a shape-only fake implementation and a registered backward, so torch.compile traces
# a step through it without a graph break, and the eager path is the same code.
# ``constants``: intrinsics, keypoints2d, keypoints_conf, joints3d, joints3d_conf, contact_joints;
# ``floats``: sigma, conf_threshold, near, inv_frames, inv_pairs, inv_accels; ``ints``: root,
# window. ``shared_points``: the 2D keypoints are the joints, passed as both ``keypoints_world``
# and ``joints``; the backward then adds both terms into the joints' gradient.


def _kernel_args(variables, constants, floats, ints) -> list:
    """The kernels' leading arguments, in their signatures' order."""
    keypoints_world, rot, trans, joints, contact = variables
    intrinsics, kp2d, kp_conf, j3d, j3d_conf, contact_joints = constants
    sigma, conf_threshold, near, inv_frames, inv_pairs, inv_accels = floats
    root, window = ints
    return [
        keypoints_world, rot, trans, intrinsics, kp2d, kp_conf, sigma, conf_threshold, near,
        joints, j3d, j3d_conf, root, contact, contact_joints, window, inv_frames, inv_pairs, inv_accels,
    ]  # fmt: skip


@torch.library.custom_op("coin_warp::body_losses", mutates_args=())
def body_losses_op(
    keypoints_world: torch.Tensor,
    rot: torch.Tensor,
    trans: torch.Tensor,
    joints: torch.Tensor,
    contact: torch.Tensor,
    constants: list[torch.Tensor],
    floats: list[float],
    ints: list[int],
    shared_points: bool,
    strategy: str,
) -> torch.Tensor:
    """The (4,) terms of flattened (N, ...) inputs: one forward launch (and, per frame, one torch.sum)."""
    args = _kernel_args((keypoints_world, rot, trans, joints, contact), constants, floats, ints)
    n = joints.shape[0]
    lanes = max(keypoints_world.shape[1], joints.shape[1])
    if strategy == "tiled":
        terms = torch.zeros(4, dtype=joints.dtype, device=joints.device)
        blocks = -(-n * lanes // TILED_FORWARD_BLOCK) if joints.is_cuda else n
        launch(
            body_losses_tiled_forward,
            blocks,
            inputs=[*args, lanes, blocks],
            accumulators=[terms],  # one atomic add per block and term
            like=joints,
            tile_block=TILED_FORWARD_BLOCK,
        )
        return terms
    frame_terms = torch.empty(n, 4, dtype=joints.dtype, device=joints.device)
    launch(body_losses_forward, n, inputs=args, outputs=[frame_terms], like=joints)
    return frame_terms.sum(dim=0)


@body_losses_op.register_fake
def _(keypoints_world, rot, trans, joints, *rest):
    return joints.new_empty(4)


@torch.library.custom_op("coin_warp::body_losses_backward", mutates_args=())
def body_losses_backward_op(
    grad_terms: torch.Tensor,
    keypoints_world: torch.Tensor,
    rot: torch.Tensor,
    trans: torch.Tensor,
    joints: torch.Tensor,
    contact: torch.Tensor,
    constants: list[torch.Tensor],
    floats: list[float],
    ints: list[int],
    shared_points: bool,
    strategy: str,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients (keypoints_world, rot, trans, joints, contact) of the (4,) upstream ``grad_terms``.

    With ``shared_points`` the keypoints' share is in the joints' gradient and the first is empty.
    """
    variables = (keypoints_world, rot, trans, joints, contact)
    # strided as it comes (loss.sum() hands back a stride-0 expand): no copy kernel
    args = [*_kernel_args(variables, constants, floats, ints), grad_terms]
    # Five buffers, not views of one: a custom operator's outputs may not alias each other.
    make = torch.empty if strategy == "tiled" else torch.zeros  # tiled writes every element once
    like = dict(dtype=joints.dtype, device=joints.device)
    grad_rot, grad_trans, grad_joints, grad_contact = (make(x.shape, **like) for x in variables[1:])
    grad_points = make((0, 3) if shared_points else keypoints_world.shape, **like)
    # the kernels add the keypoints' share into the joints' gradient when they are shared
    grads = (grad_joints if shared_points else grad_points, grad_rot, grad_trans, grad_joints, grad_contact)
    lanes = max(keypoints_world.shape[1], joints.shape[1])
    if strategy == "tiled":
        launch(
            body_losses_tiled_backward,
            joints.shape[0],
            inputs=[*args, int(shared_points), lanes],
            outputs=grads,
            like=joints,
            tile_block=TILED_BACKWARD_BLOCK,
        )
    else:  # each frame's thread adds its terms' shares into zeroed buffers
        launch(body_losses_backward, joints.shape[0], inputs=args, accumulators=grads, like=joints)
    return grad_points, grad_rot, grad_trans, grad_joints, grad_contact


@body_losses_backward_op.register_fake
def _(grad_terms, keypoints_world, rot, trans, joints, contact, constants, floats, ints, shared_points, strategy):
    points = joints.new_empty((0, 3)) if shared_points else torch.empty_like(keypoints_world)
    return points, torch.empty_like(rot), torch.empty_like(trans), torch.empty_like(joints), torch.empty_like(contact)


def _setup_body_losses(ctx, inputs, output) -> None:
    variables, (constants, *rest) = inputs[:5], inputs[5:]
    ctx.save_for_backward(*variables, *constants)
    ctx.rest = rest  # floats, ints, shared_points, strategy


def _body_losses_grad(ctx, grad_terms):
    variables, constants = ctx.saved_tensors[:5], list(ctx.saved_tensors[5:])
    floats, ints, shared_points, strategy = ctx.rest
    grads = body_losses_backward_op(grad_terms, *variables, constants, floats, ints, shared_points, strategy)
    # the same structure as the inputs: one None per constant tensor, one per non-tensor argument
    return (None if shared_points else grads[0], *grads[1:], [None] * len(constants), None, None, None, None)


body_losses_op.register_autograd(_body_losses_grad, setup_context=_setup_body_losses)


def body_losses(
    joints_world: torch.Tensor,
    R_w2c: torch.Tensor,
    t_w2c: torch.Tensor,
    K: torch.Tensor,
    keypoints2d: torch.Tensor,
    keypoints_conf: torch.Tensor,
    joints3d: torch.Tensor,
    joints3d_conf: torch.Tensor,
    contact: torch.Tensor,
    *,
    keypoints_world: torch.Tensor | None = None,
    sigma: float = 100.0,
    conf_threshold: float = 0.3,
    near: float = 0.05,
    root: int = 0,
    contact_joints=CONTACT_JOINTS,
    check_values: bool = True,
    strategy: str | None = None,
) -> torch.Tensor:
    """The four body terms at once: a (4,) tensor [L2D, L3D, Lcontact, Lsmooth] (``BODY_TERMS``).

    Each value equals its standalone function (``reprojection_loss``, ``joints3d_loss`` with
    ``rotation=R_w2c``, ``contact_loss``, ``smoothness_loss`` of the joints).

    Args:
        joints_world: (T, J, 3) or (B, T, J, 3) world joints [m]; T >= 3.
        R_w2c, t_w2c: (*F, 3, 3), (*F, 3) world-to-camera cameras; F the frame dimensions above.
        K: (3, 3) or (*F, 3, 3) intrinsics.
        keypoints2d, keypoints_conf: (*F, Kp, 2) [px] and (*F, Kp) detections.
        joints3d, joints3d_conf: (*F, J, 3) camera-space detected joints [m] and (*F, J) weights.
        contact: (*F, C) contact probabilities of ``contact_joints``.
        keypoints_world: (*F, Kp, 3) points matched to the 2D keypoints (default: the joints).
        sigma, conf_threshold, near: as in ``reprojection_loss``.
        root: root joint of L3D.
        contact_joints: C distinct joint indices.
        check_values: also check finiteness and ranges (a device sync on CUDA).
        strategy: "per_frame" (a thread per frame) or "tiled" (a block per frame, a thread
            per keypoint/joint on CUDA); same values and gradients up to rounding (STRATEGIES).
            Default: ``default_strategy`` of the joints' device.

    Returns:
        (4,) tensor, differentiable w.r.t. joints_world, keypoints_world, R_w2c, t_w2c, contact.
    """
    if joints_world.dim() not in (3, 4):
        raise InputError(f"joints_world: expected shape (T, J, 3) or (B, T, J, 3), got {tuple(joints_world.shape)}")
    frames = tuple(joints_world.shape[:-2])
    nb, nt = (1, frames[0]) if len(frames) == 1 else frames
    nj = joints_world.shape[-2]
    if nj == 0:
        raise InputError(f"joints_world: expected at least one joint, got shape {tuple(joints_world.shape)}")
    points = joints_world if keypoints_world is None else keypoints_world
    if points.dim() != len(frames) + 2:
        raise InputError(f"keypoints_world: expected shape (*F, Kp, 3), got {tuple(points.shape)}")
    nk = points.shape[-2]
    index = contact_index(contact_joints, joints_world.shape[-2], joints_world.device)
    nc = index.numel()
    shapes = dict(
        joints_world=(joints_world, (*frames, nj, 3)),
        keypoints_world=(points, (*frames, nk, 3)),
        R_w2c=(R_w2c, (*frames, 3, 3)),
        t_w2c=(t_w2c, (*frames, 3)),
        keypoints2d=(keypoints2d, (*frames, nk, 2)),
        keypoints_conf=(keypoints_conf, (*frames, nk)),
        joints3d=(joints3d, (*frames, nj, 3)),
        joints3d_conf=(joints3d_conf, (*frames, nj)),
        contact=(contact, (*frames, nc)),
    )
    for name, (x, shape) in shapes.items():
        check_tensor(name, x, shape, finite=check_values)
        check_float_like(name, x, joints_world)
    check_float_like("K", K, joints_world)
    if nt < 3:
        raise InputError(f"joints_world: expected at least 3 frames per window (for accelerations), got {nt}")
    if not 0 <= root < nj:
        raise InputError(f"root: expected a joint index in [0, {nj}), got {root}")
    strategy = default_strategy(joints_world.device) if strategy is None else strategy
    if strategy not in STRATEGIES:
        raise InputError(f"strategy: expected one of {STRATEGIES}, got {strategy!r}")
    if sigma <= 0 or near <= 0:
        raise InputError(f"sigma and near: expected positive values, got sigma={sigma}, near={near}")
    if check_values:
        check_range("keypoints_conf", keypoints_conf, 0.0, float("inf"))
        check_range("joints3d_conf", joints3d_conf, 0.0, float("inf"))
        check_range("contact", contact, 0.0, 1.0)
    n = nb * nt
    constants = (
        camera_matrices(K, frames, finite=check_values),
        keypoints2d.reshape(n, nk, 2).detach().contiguous(),
        keypoints_conf.reshape(n, nk).detach().contiguous(),
        joints3d.reshape(n, nj, 3).detach().contiguous(),
        joints3d_conf.reshape(n, nj).detach().contiguous(),
        index,
    )
    flat_joints = joints_world.reshape(n, nj, 3).contiguous()
    floats = [float(sigma), float(conf_threshold), float(near), 1.0 / n, 1.0 / (nb * (nt - 1)), 1.0 / (nb * (nt - 2))]
    return body_losses_op(
        flat_joints if keypoints_world is None else points.reshape(n, nk, 3).contiguous(),
        R_w2c.reshape(n, 3, 3).contiguous(),
        t_w2c.reshape(n, 3).contiguous(),
        flat_joints,
        contact.reshape(n, nc).contiguous(),
        list(constants),
        floats,
        [int(root), nt],
        keypoints_world is None,
        strategy,
    )
