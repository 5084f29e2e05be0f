"""Body-model kernels: Rodrigues, forward kinematics and linear blend skinning.

Each has a hand-written backward kernel: Warp's automatic adjoint would not replay the
24-joint loops (WARP-NOTES) and would turn skinning's gathers into atomics on every read.
All kernels are generic over float32/float64.  Shapes: N frames, J = 24 joints, K skinned
vertices, W weights per vertex (the most any vertex has: exact, not truncated).

The bridges at the bottom (``axis_angle_to_matrix``, ``pose_skeleton``, ``skin``) have the
signatures of the torch reference (coin_warp.body.reference), so BodyModel swaps backends.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, fields
from typing import Any

import torch
import warp as wp

from coin_warp.kernels.launching import element_kinds, launch
from coin_warp.warp_runtime import init_warp

init_warp()
# Every backward here is hand-written: don't compile Warp's adjoints (halves compile time).
wp.set_module_options({"enable_backward": False})

NUM_JOINTS = 24
# Skinning's transform gradient sums over each joint's vertices in chunks of this many
# (vertex, weight) entries: enough threads to fill a GPU, few atomics per output.
CHUNK = 64


# --------------------------------------------------------------------------- Rodrigues
@wp.func
def rodrigues_coefficients(t2: Any):
    """A = sin t / t, b = (1 - cos t) / t^2 and c = a'/t, d = b'/t for t^2 = |r|^2.

    Below t = 0.1 the closed forms lose precision to cancellation (c and d badly so in
    float32), so their Taylor series in t^2 are used; four terms are exact to float64 there.
    """
    one = type(t2)(1.0)
    if t2 < type(t2)(0.01):
        a = one - t2 / type(t2)(6.0) + t2 * t2 / type(t2)(120.0) - t2 * t2 * t2 / type(t2)(5040.0)
        b = type(t2)(0.5) - t2 / type(t2)(24.0) + t2 * t2 / type(t2)(720.0) - t2 * t2 * t2 / type(t2)(40320.0)
        c = -one / type(t2)(3.0) + t2 / type(t2)(30.0) - t2 * t2 / type(t2)(840.0) + t2 * t2 * t2 / type(t2)(45360.0)
        d = (
            -one / type(t2)(12.0)
            + t2 / type(t2)(180.0)
            - t2 * t2 / type(t2)(6720.0)
            + t2 * t2 * t2 / type(t2)(453600.0)
        )
        return a, b, c, d
    t = wp.sqrt(t2)
    s = wp.sin(t)
    co = wp.cos(t)
    a = s / t
    b = (one - co) / t2
    c = (t * co - s) / (t2 * t)
    d = (t * s - type(t2)(2.0) * (one - co)) / (t2 * t2)
    return a, b, c, d


@wp.func
def vee_antisymmetric(m: Any):
    """(m21 - m12, m02 - m20, m10 - m01): the inner products of m with skew(e_k)."""
    return type(m[0])(m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])


@wp.func
def rodrigues(r: Any):
    """Axis-angle r -> R = I + a K + b K^2, K = skew(r)."""
    a, b, c, d = rodrigues_coefficients(wp.dot(r, r))
    K = wp.skew(r)
    return wp.identity(n=3, dtype=type(r[0])) + a * K + b * (K * K)


@wp.func
def rodrigues_backward(r: Any, G: Any):
    """dL/dr from dL/dR = G: a vee(G) - b (vee(GK) + vee(KG)) + r (c <G,K> + d <G,K^2>)."""
    a, b, c, d = rodrigues_coefficients(wp.dot(r, r))
    K = wp.skew(r)
    return (
        a * vee_antisymmetric(G)
        - b * (vee_antisymmetric(G * K) + vee_antisymmetric(K * G))
        + r * (c * wp.ddot(G, K) + d * wp.ddot(G, K * K))
    )


@wp.kernel
def axis_angle_to_matrix_kernel(
    axis_angle: wp.array(dtype=Any),  # (M,) vec3 axis-angle [rad]
    # outputs
    rotation: wp.array(dtype=Any),  # (M,) mat33
):
    """Rodrigues: rotation[i] = exp(skew(axis_angle[i])); a thread per rotation."""
    i = wp.tid()
    rotation[i] = rodrigues(axis_angle[i])


@wp.kernel
def axis_angle_to_matrix_backward_kernel(
    axis_angle: wp.array(dtype=Any),  # (M,) vec3
    grad_rotation: wp.array(dtype=Any),  # (M,) mat33 dL/dR
    # outputs
    grad_axis_angle: wp.array(dtype=Any),  # (M,) vec3 dL/dr
):
    """dL/dr from dL/dR for each rotation (rodrigues_backward); a thread per rotation."""
    i = wp.tid()
    grad_axis_angle[i] = rodrigues_backward(axis_angle[i], grad_rotation[i])


element_kinds(axis_angle_to_matrix_kernel, axis_angle="v", rotation="m")
element_kinds(axis_angle_to_matrix_backward_kernel, axis_angle="v", grad_rotation="m", grad_axis_angle="v")


# --------------------------------------------------------------------------- kinematics
@wp.func
def rest_joint(n: int, j: int, betas: Any, joint_template: Any, joint_shapedirs: Any):
    """Joint j of frame n at rest: template + sum_b shapedirs[j, :, b] * betas[n, b]."""
    jr = joint_template[j]
    for b in range(betas.shape[1]):
        jr = jr + type(jr)(joint_shapedirs[j, 0, b], joint_shapedirs[j, 1, b], joint_shapedirs[j, 2, b]) * betas[n, b]
    return jr


@wp.func
def store_joint(
    n: int,
    j: int,
    R: Any,
    Rw: Any,
    J: Any,
    jr: Any,
    rotation: Any,
    world_rotation: Any,
    joints: Any,
    joints_rest: Any,
    transform_translation: Any,
):
    """Write joint j of frame n: local and world rotation, posed and rest position, skinning's translation.

    Skinning's translation is J - Rw Jr: the transform taking a rest point to its posed place.
    """
    rotation[n, j] = R
    world_rotation[n, j] = Rw
    joints[n, j] = J
    joints_rest[n, j] = jr
    transform_translation[n, j] = J - Rw * jr


@wp.kernel
def pose_skeleton_kernel(
    global_orient: wp.array(dtype=Any),  # (N,) vec3 root axis-angle [rad]
    body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3 axis-angle [rad]
    betas: wp.array2d(dtype=Any),  # (N, B) shape coefficients
    joint_template: wp.array(dtype=Any),  # (J,) vec3 rest joints at betas = 0 [m]
    joint_shapedirs: wp.array3d(dtype=Any),  # (J, 3, B) rest-joint shape directions [m]
    parents: wp.array(dtype=wp.int32),  # (J,) parents before children, -1 at the root
    # outputs
    rotation: wp.array2d(dtype=Any),  # (N, J) mat33 local rotations
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 posed joints [m]
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3 shaped rest joints [m]
    transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3 J - Rw Jr: skinning's translation [m]
):
    """Shape, pose and walk the kinematic tree of frame n root-first; a thread per frame."""
    # One thread per frame: shape the rest joints, Rodrigues, then walk the tree root-first
    # (a parent's result is already in its output slot), all without leaving the thread.
    n = wp.tid()
    jr = rest_joint(n, 0, betas, joint_template, joint_shapedirs)
    R = rodrigues(global_orient[n])
    store_joint(n, 0, R, R, jr, jr, rotation, world_rotation, joints, joints_rest, transform_translation)
    for j in range(1, parents.shape[0]):
        p = parents[j]
        jr = rest_joint(n, j, betas, joint_template, joint_shapedirs)
        R = rodrigues(body_pose[n, j - 1])
        Rp = world_rotation[n, p]
        J = joints[n, p] + Rp * (jr - joints_rest[n, p])
        store_joint(n, j, R, Rp * R, J, jr, rotation, world_rotation, joints, joints_rest, transform_translation)


@wp.kernel
def pose_skeleton_backward_kernel(
    global_orient: wp.array(dtype=Any),  # (N,) vec3
    body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3
    joint_shapedirs: wp.array3d(dtype=Any),  # (J, 3, B)
    parents: wp.array(dtype=wp.int32),  # (J,)
    rotation: wp.array2d(dtype=Any),  # (N, J) mat33, from the forward pass
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33, from the forward pass
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3, from the forward pass
    grad_transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3
    # inputs used as scratch: dL/d(output) on entry, overwritten (the launch passes them as inputs)
    grad_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3
    # outputs
    grad_global_orient: wp.array(dtype=Any),  # (N,) vec3
    grad_body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3
    grad_betas: wp.array2d(dtype=Any),  # (N, B)
):
    """Gradients of pose_skeleton_kernel's outputs, the tree walked leaves-first; a thread per frame."""
    n = wp.tid()
    num_joints = parents.shape[0]
    # t_j = J_j - Rw_j Jr_j
    for j in range(num_joints):
        g = grad_transform_translation[n, j]
        Rw = world_rotation[n, j]
        grad_joints[n, j] = grad_joints[n, j] + g
        grad_world_rotation[n, j] = grad_world_rotation[n, j] - wp.outer(g, joints_rest[n, j])
        grad_joints_rest[n, j] = grad_joints_rest[n, j] - wp.transpose(Rw) * g
    # Leaves first: when joint j is reached, all its children have added into its slots.
    #   J_j = J_p + Rw_p (Jr_j - Jr_p)      Rw_j = Rw_p R_j
    for j in range(num_joints - 1, 0, -1):
        p = parents[j]
        Rp = world_rotation[n, p]
        gJ = grad_joints[n, j]
        gRw = grad_world_rotation[n, j]
        g_offset = wp.transpose(Rp) * gJ
        grad_joints[n, p] = grad_joints[n, p] + gJ
        grad_world_rotation[n, p] = (
            grad_world_rotation[n, p]
            + wp.outer(gJ, joints_rest[n, j] - joints_rest[n, p])
            + gRw * wp.transpose(rotation[n, j])
        )
        grad_joints_rest[n, j] = grad_joints_rest[n, j] + g_offset
        grad_joints_rest[n, p] = grad_joints_rest[n, p] - g_offset
        grad_body_pose[n, j - 1] = rodrigues_backward(body_pose[n, j - 1], grad_rotation[n, j] + wp.transpose(Rp) * gRw)
    grad_global_orient[n] = rodrigues_backward(global_orient[n], grad_rotation[n, 0] + grad_world_rotation[n, 0])
    grad_joints_rest[n, 0] = grad_joints_rest[n, 0] + grad_joints[n, 0]
    # Jr_j = template_j + sum_b shapedirs[j, :, b] betas_b
    for b in range(grad_betas.shape[1]):
        acc = type(joint_shapedirs[0, 0, 0])(0.0)
        for j in range(num_joints):
            g = grad_joints_rest[n, j]
            acc = (
                acc
                + g[0] * joint_shapedirs[j, 0, b]
                + g[1] * joint_shapedirs[j, 1, b]
                + g[2] * joint_shapedirs[j, 2, b]
            )
        grad_betas[n, b] = acc


@wp.kernel
def pose_skeleton_parallel_kernel(
    global_orient: wp.array(dtype=Any),  # (N,) vec3 root axis-angle [rad]
    body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3 axis-angle [rad]
    betas: wp.array2d(dtype=Any),  # (N, B) shape coefficients
    joint_template: wp.array(dtype=Any),  # (J,) vec3 rest joints at betas = 0 [m]
    joint_shapedirs: wp.array3d(dtype=Any),  # (J, 3, B) rest-joint shape directions [m]
    ancestors: wp.array2d(dtype=wp.int32),  # (J, J) row j: the path root..j, then padding
    depth: wp.array(dtype=wp.int32),  # (J,) joints on that path (the root's is 1)
    # outputs: as pose_skeleton_kernel's
    rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 [m]
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3 [m]
    transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3 [m]
):
    """pose_skeleton_kernel's outputs with a thread per (frame, joint), each walking its path from the root."""
    # One thread per (frame, joint), for GPUs: each thread walks its own path from the root
    # (SMPL's is at most 9 joints long), redoing its ancestors' Rodrigues in registers.  The
    # per-frame kernel's one thread chains 24 joints through global memory: latency-bound,
    # with only N threads in flight.  The repeated work is ~5x the arithmetic, which a GPU
    # hides and a CPU (Warp runs CPU kernels on one thread) does not.
    n, j = wp.tid()
    jr = rest_joint(n, 0, betas, joint_template, joint_shapedirs)
    R = rodrigues(global_orient[n])
    Rw = R
    J = jr
    for k in range(1, depth[j]):
        i = ancestors[j, k]
        jr_i = rest_joint(n, i, betas, joint_template, joint_shapedirs)
        R = rodrigues(body_pose[n, i - 1])
        J = J + Rw * (jr_i - jr)
        Rw = Rw * R
        jr = jr_i
    store_joint(n, j, R, Rw, J, jr, rotation, world_rotation, joints, joints_rest, transform_translation)


@wp.kernel
def pose_skeleton_parallel_backward_kernel(
    global_orient: wp.array(dtype=Any),  # (N,) vec3
    body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3
    parents: wp.array(dtype=wp.int32),  # (J,)
    descendants: wp.array2d(dtype=wp.int32),  # (J, J) row j: j and its subtree, then padding
    num_descendants: wp.array(dtype=wp.int32),  # (J,)
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33, from the forward pass
    joints: wp.array2d(dtype=Any),  # (N, J) vec3, from the forward pass
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3, from the forward pass
    # dL/d(output); an output's flag is 0 when it got no gradient (its array is then not read)
    grad_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3
    grad_transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3
    has_rotation: int,
    has_world_rotation: int,
    has_joints: int,
    has_joints_rest: int,
    has_transform_translation: int,
    # outputs
    grad_global_orient: wp.array(dtype=Any),  # (N,) vec3
    grad_body_pose: wp.array2d(dtype=Any),  # (N, J-1) vec3
    grad_joints_rest_total: wp.array2d(dtype=Any),  # (N, J) vec3 dL/dJr, all paths: betas' gradient follows in torch
):
    """Gradients of the skeleton's outputs with a thread per (frame, joint), gathered over its subtree."""
    # Thread (n, j) gathers what joint j's subtree asks of it, without the per-frame kernel's
    # leaves-first chain.  With g_k, G_k the direct gradients of joint k's position and world
    # rotation (t_k = J_k - Rw_k Jr_k folded in) and the sums over k in subtree(j)
    #   b_j = sum g_k,   A_j = sum (G_k Rw_k^T + g_k J_k^T),
    # Rw_k = Rw_p R_j (Rw_j^T Rw_k) and J_k = J_j + Rw_p R_j Rw_j^T (J_k - J_j) give
    #   dL/dR_j  = Rw_p^T (A_j - b_j J_j^T) Rw_j
    #   dL/dJr_j = Rw_p^T b_j - Rw_j^T (b_j - g_j) - Rw_j^T gt_j  (+ the direct dL/dJr_j)
    # with Rw_p = I at the root (J_j = J_p + Rw_p (Jr_j - Jr_p); the children's b sum to b_j - g_j).
    n, j = wp.tid()
    Rw = world_rotation[n, j]
    Jj = joints[n, j]
    zero = Jj - Jj
    A = wp.outer(zero, zero)
    b = zero
    g_self = zero
    gt_self = zero
    for k in range(num_descendants[j]):
        d = descendants[j, k]
        g = zero
        G = wp.outer(zero, zero)
        if has_joints != 0:
            g = grad_joints[n, d]
        if has_transform_translation != 0:
            gt = grad_transform_translation[n, d]
            g = g + gt
            G = G - wp.outer(gt, joints_rest[n, d])
            if k == 0:
                gt_self = gt
        if has_world_rotation != 0:
            G = G + grad_world_rotation[n, d]
        A = A + G * wp.transpose(world_rotation[n, d]) + wp.outer(g, joints[n, d])
        b = b + g
        if k == 0:
            g_self = g
    RwT = wp.transpose(Rw)
    M = (A - wp.outer(b, Jj)) * Rw
    gJr = -(RwT * (b - g_self)) - RwT * gt_self
    p = parents[j]
    if p >= 0:
        RpT = wp.transpose(world_rotation[n, p])
        M = RpT * M
        gJr = gJr + RpT * b
    else:
        gJr = gJr + b
    if has_rotation != 0:
        M = M + grad_rotation[n, j]
    if has_joints_rest != 0:
        gJr = gJr + grad_joints_rest[n, j]
    grad_joints_rest_total[n, j] = gJr
    if j == 0:
        grad_global_orient[n] = rodrigues_backward(global_orient[n], M)
    else:
        grad_body_pose[n, j - 1] = rodrigues_backward(body_pose[n, j - 1], M)


element_kinds(
    pose_skeleton_kernel,
    global_orient="v",
    body_pose="v",
    joint_template="v",
    rotation="m",
    world_rotation="m",
    joints="v",
    joints_rest="v",
    transform_translation="v",
)
element_kinds(
    pose_skeleton_backward_kernel,
    global_orient="v",
    body_pose="v",
    rotation="m",
    world_rotation="m",
    joints_rest="v",
    grad_transform_translation="v",
    grad_rotation="m",
    grad_world_rotation="m",
    grad_joints="v",
    grad_joints_rest="v",
    grad_global_orient="v",
    grad_body_pose="v",
)

element_kinds(
    pose_skeleton_parallel_kernel,
    global_orient="v",
    body_pose="v",
    joint_template="v",
    rotation="m",
    world_rotation="m",
    joints="v",
    joints_rest="v",
    transform_translation="v",
)
element_kinds(
    pose_skeleton_parallel_backward_kernel,
    global_orient="v",
    body_pose="v",
    world_rotation="m",
    joints="v",
    joints_rest="v",
    grad_rotation="m",
    grad_world_rotation="m",
    grad_joints="v",
    grad_joints_rest="v",
    grad_transform_translation="v",
    grad_global_orient="v",
    grad_body_pose="v",
    grad_joints_rest_total="v",
)


# --------------------------------------------------------------------------- skinning
@wp.func
def blended_transform(
    n: int, k: int, weight_joint: Any, weight: Any, transform_rotation: Any, transform_translation: Any
):
    """Sum_w weight[k, w] * (R, t)[n, joint[k, w]]: the vertex's blended rest-to-posed transform."""
    j = weight_joint[k, 0]
    w = weight[k, 0]
    R = w * transform_rotation[n, j]
    t = w * transform_translation[n, j]
    for i in range(1, weight.shape[1]):
        j = weight_joint[k, i]
        w = weight[k, i]
        R = R + w * transform_rotation[n, j]
        t = t + w * transform_translation[n, j]
    return R, t


@wp.kernel
def skin_kernel(
    points_rest: wp.array2d(dtype=Any),  # (N, K) vec3 posed-rest vertices (blend shapes applied) [m]
    weight_joint: wp.array2d(dtype=wp.int32),  # (K, W) joint of each weight
    weight: wp.array2d(dtype=Any),  # (K, W) skinning weights (0 for padding)
    transform_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3 [m]
    # outputs
    points: wp.array2d(dtype=Any),  # (N, K) vec3 skinned vertices [m]
):
    """Linear blend skinning, a thread per (frame, vertex): v = (sum_w weight R_j) v_rest + sum_w weight t_j."""
    n, k = wp.tid()
    R, t = blended_transform(n, k, weight_joint, weight, transform_rotation, transform_translation)
    points[n, k] = R * points_rest[n, k] + t


@wp.kernel
def skin_backward_points_kernel(
    grad_points: wp.array2d(dtype=Any),  # (N, K) vec3 dL/dv
    weight_joint: wp.array2d(dtype=wp.int32),  # (K, W)
    weight: wp.array2d(dtype=Any),  # (K, W)
    transform_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    transform_translation: wp.array2d(dtype=Any),  # (N, J) vec3
    # outputs
    grad_points_rest: wp.array2d(dtype=Any),  # (N, K) vec3
):
    """dL/d(points_rest) = (blended R)^T dL/d(points); a thread per (frame, vertex)."""
    n, k = wp.tid()
    R, t = blended_transform(n, k, weight_joint, weight, transform_rotation, transform_translation)
    grad_points_rest[n, k] = wp.transpose(R) * grad_points[n, k]


@wp.kernel
def skin_backward_transforms_kernel(
    grad_points: wp.array2d(dtype=Any),  # (N, K) vec3 dL/dv
    points_rest: wp.array2d(dtype=Any),  # (N, K) vec3
    entry_vertex: wp.array(dtype=wp.int32),  # (E,) vertex of each (vertex, joint) weight, by joint
    entry_weight: wp.array(dtype=Any),  # (E,) its weight
    chunk_joint: wp.array(dtype=wp.int32),  # (C,) joint of each chunk of entries
    chunk_start: wp.array(dtype=wp.int32),  # (C,) first entry of the chunk
    chunk_end: wp.array(dtype=wp.int32),  # (C,) one past its last entry
    # accumulators, zero on entry
    grad_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_translation: wp.array2d(dtype=Any),  # (N, J) vec3
):
    """dL/dR_j and dL/dt_j summed over chunks of joint j's weighted vertices; a thread per (frame, chunk)."""
    # dL/dR_j = sum_k w_kj g_k v_k^T and dL/dt_j = sum_k w_kj g_k over joint j's vertices: a
    # gather over a chunk of the joint's entries, then one atomic add per chunk.
    n, c = wp.tid()
    e = chunk_start[c]
    k = entry_vertex[e]
    g = entry_weight[e] * grad_points[n, k]
    gR = wp.outer(g, points_rest[n, k])
    gt = g
    for e in range(chunk_start[c] + 1, chunk_end[c]):
        k = entry_vertex[e]
        g = entry_weight[e] * grad_points[n, k]
        gR = gR + wp.outer(g, points_rest[n, k])
        gt = gt + g
    j = chunk_joint[c]
    wp.atomic_add(grad_rotation, n, j, gR)
    wp.atomic_add(grad_translation, n, j, gt)


_transforms = dict(transform_rotation="m", transform_translation="v")
element_kinds(skin_kernel, points_rest="v", points="v", **_transforms)
element_kinds(skin_backward_points_kernel, grad_points="v", grad_points_rest="v", **_transforms)
element_kinds(
    skin_backward_transforms_kernel, grad_points="v", points_rest="v", grad_rotation="m", grad_translation="v"
)


@dataclass(frozen=True)
class SkinningLayout:
    """Sparse skinning weights of K vertices in the two layouts the kernels read.

    By vertex (forward, point gradients): ``weight_joint`` / ``weight`` (K, W), W the most
    nonzero weights any vertex has, padded with weight 0.  By joint (transform gradients):
    entries sorted by joint, cut into chunks of at most CHUNK entries of one joint.
    """

    weight_joint: torch.Tensor  # (K, W) int32
    weight: torch.Tensor  # (K, W)
    entry_vertex: torch.Tensor  # (E,) int32
    entry_weight: torch.Tensor  # (E,)
    chunk_joint: torch.Tensor  # (C,) int32
    chunk_start: torch.Tensor  # (C,) int32
    chunk_end: torch.Tensor  # (C,) int32

    def tables(self) -> tuple[torch.Tensor, ...]:
        """The seven tables in field order: the trailing arguments of ``skin_op``."""
        return tuple(getattr(self, f.name) for f in fields(self))

    @staticmethod
    def from_dense(weights: torch.Tensor) -> SkinningLayout:
        """Build from dense (K, J) weights (exact: every nonzero weight is kept)."""
        K, J = weights.shape
        nonzero = weights != 0
        W = max(int(nonzero.sum(1).max()), 1)
        # Per vertex, its nonzero weights first (stable sort keeps joint order among them).
        order = torch.sort((~nonzero).to(torch.int8), dim=1, stable=True).indices[:, :W]
        weight = torch.gather(weights, 1, order)
        weight_joint = torch.where(weight != 0, order, torch.zeros_like(order)).to(torch.int32)
        # By joint: the nonzero entries, column-major, cut into chunks.
        joint_of, vertex_of = torch.nonzero(nonzero.T, as_tuple=True)
        entry_weight = weights[vertex_of, joint_of]
        counts = torch.bincount(joint_of, minlength=J).cpu()
        starts, ends, joints = [], [], []
        offset = 0
        for j, count in enumerate(counts.tolist()):
            for s in range(offset, offset + count, CHUNK):
                starts.append(s)
                ends.append(min(s + CHUNK, offset + count))
                joints.append(j)
            offset += count
        as_int = lambda x: torch.as_tensor(x, dtype=torch.int32, device=weights.device)  # noqa: E731
        return SkinningLayout(
            weight_joint=weight_joint.contiguous(),
            weight=weight.contiguous(),
            entry_vertex=vertex_of.to(torch.int32),
            entry_weight=entry_weight.contiguous(),
            chunk_joint=as_int(joints),
            chunk_start=as_int(starts),
            chunk_end=as_int(ends),
        )


# --------------------------------------------------------------------------- torch bridges
class _AxisAngleToMatrix(torch.autograd.Function):
    @staticmethod
    def forward(ctx, axis_angle):
        flat = axis_angle.detach().reshape(-1, 3).contiguous()
        rotation = flat.new_empty(flat.shape[0], 3, 3)
        launch(axis_angle_to_matrix_kernel, flat.shape[0], inputs=[flat], outputs=[rotation], like=flat)
        ctx.save_for_backward(flat)
        ctx.input_shape = axis_angle.shape
        return rotation.reshape(axis_angle.shape[:-1] + (3, 3))

    @staticmethod
    def backward(ctx, grad_rotation):
        (flat,) = ctx.saved_tensors
        grad_rotation = grad_rotation.reshape(-1, 3, 3).contiguous()
        grad = torch.empty_like(flat)
        launch(
            axis_angle_to_matrix_backward_kernel, flat.shape[0], inputs=[flat, grad_rotation], outputs=[grad], like=flat
        )
        return grad.reshape(ctx.input_shape)


@dataclass(frozen=True)
class KinematicTree:
    """A kinematic tree's tables for the skeleton kernels (int32, on one device).

    ``ancestors`` row j holds the path root..j and ``descendants`` row j holds j and then its
    subtree, each padded with -1; ``depth`` and ``num_descendants`` give the lengths.
    """

    parents: torch.Tensor  # (J,)
    ancestors: torch.Tensor  # (J, J)
    depth: torch.Tensor  # (J,)
    descendants: torch.Tensor  # (J, J)
    num_descendants: torch.Tensor  # (J,)

    def tables(self) -> tuple[torch.Tensor, ...]:
        """The five tables in field order: ``pose_skeleton_op``'s arguments after the shape's."""
        return tuple(getattr(self, f.name) for f in fields(self))

    @staticmethod
    def from_parents(parents: list[int], device: torch.device) -> KinematicTree:
        """The tables of a tree given by each joint's parent (-1 at the root), parents before children."""
        J = len(parents)
        paths: list[list[int]] = []
        for j, p in enumerate(parents):
            if p >= j or (p < 0 and j != 0) or (j == 0 and p >= 0):
                raise ValueError(f"parents: expected the root at 0 and parents before children, got {parents}")
            paths.append([j] if p < 0 else paths[p] + [j])
        subtrees = [[k for k in range(J) if j in paths[k]] for j in range(J)]  # j first: paths end at k

        def padded(rows: list[list[int]]) -> torch.Tensor:
            table = torch.full((J, J), -1, dtype=torch.int32)
            for r, row in enumerate(rows):
                table[r, : len(row)] = torch.tensor(row, dtype=torch.int32)
            return table.to(device)

        lengths = lambda rows: torch.tensor([len(r) for r in rows], dtype=torch.int32, device=device)  # noqa: E731
        return KinematicTree(
            torch.tensor(parents, dtype=torch.int32, device=device),
            padded(paths),
            lengths(paths),
            padded(subtrees),
            lengths(subtrees),
        )


# parents tensor -> (the tensor, its tables): a body's parents buffer is read back once, not per call.
_TREES: dict[tuple, tuple] = {}


def kinematic_tree(parents: torch.Tensor, device: torch.device) -> KinematicTree:
    """The tables of ``parents`` on ``device``, cached while that tensor lives unchanged."""
    if torch.compiler.is_compiling():
        # A traced step reads the tables an eager call built: the lookup below compares data
        # pointers, which torch.compile cannot trace (a graph break in every step).
        for ref, tree in _TREES.values():
            if ref() is parents and tree.parents.device == device:
                return tree
    return _build_kinematic_tree(parents, device)


@torch.compiler.disable
def _build_kinematic_tree(parents: torch.Tensor, device: torch.device) -> KinematicTree:
    # Never traced: tables built inside a compiled step would be that graph's outputs, which a
    # CUDA-graph replay (compile "cudagraphs", "reduce-overhead") overwrites at the next step.
    key = (parents.data_ptr(), parents.device, parents._version, device)
    hit = _TREES.get(key)
    if hit is not None and hit[0]() is parents:
        return hit[1]
    tree = KinematicTree.from_parents([int(p) for p in parents.tolist()], device)
    if len(_TREES) > 64:
        _TREES.clear()
    _TREES[key] = (weakref.ref(parents), tree)
    return tree


# "per_frame": one thread walks a frame's whole tree (least arithmetic: best on the CPU, where
# Warp runs kernels on one thread); "per_joint": a thread per (frame, joint) (best on GPUs).
STRATEGIES = ("per_frame", "per_joint")


def default_strategy(device: torch.device) -> str:
    """The skeleton kernels' thread layout when none is named: per joint on CUDA, per frame elsewhere."""
    return "per_joint" if device.type == "cuda" else "per_frame"


# The skeleton kernels as PyTorch custom operators (torch.library), so that torch.compile
# traces the body through them without a graph break; a fake implementation gives the
# outputs' shapes. The kinematic tree's tables are tensor arguments.
@torch.library.custom_op("coin_warp::pose_skeleton", mutates_args=())
def pose_skeleton_op(
    global_orient: torch.Tensor,
    body_pose: torch.Tensor,
    betas: torch.Tensor,
    joint_template: torch.Tensor,
    joint_shapedirs: torch.Tensor,
    parents: torch.Tensor,
    ancestors: torch.Tensor,
    depth: torch.Tensor,
    descendants: torch.Tensor,
    num_descendants: torch.Tensor,
    strategy: str,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """rotations, world_rotations, joints, joints_rest, transform_translation (see ``pose_skeleton``)."""
    global_orient, body_pose, betas = (x.contiguous() for x in (global_orient, body_pose, betas))
    N, J = global_orient.shape[0], parents.shape[0]
    rotation, world_rotation = (global_orient.new_empty(N, J, 3, 3) for _ in range(2))
    joints, joints_rest, transform_translation = (global_orient.new_empty(N, J, 3) for _ in range(3))
    outputs = [rotation, world_rotation, joints, joints_rest, transform_translation]
    if strategy == "per_joint":
        inputs = [global_orient, body_pose, betas, joint_template, joint_shapedirs, ancestors, depth]
        launch(pose_skeleton_parallel_kernel, (N, J), inputs=inputs, outputs=outputs, like=global_orient)
    else:
        inputs = [global_orient, body_pose, betas, joint_template, joint_shapedirs, parents]
        launch(pose_skeleton_kernel, N, inputs=inputs, outputs=outputs, like=global_orient)
    return rotation, world_rotation, joints, joints_rest, transform_translation


@pose_skeleton_op.register_fake
def _(global_orient, body_pose, betas, joint_template, joint_shapedirs, parents, *rest):
    N, J = global_orient.shape[0], parents.shape[0]
    matrices = [global_orient.new_empty(N, J, 3, 3) for _ in range(2)]
    return (*matrices, *(global_orient.new_empty(N, J, 3) for _ in range(3)))


@torch.library.custom_op("coin_warp::pose_skeleton_backward", mutates_args=())
def pose_skeleton_backward_op(
    global_orient: torch.Tensor,
    body_pose: torch.Tensor,
    joint_shapedirs: torch.Tensor,
    rotation: torch.Tensor,
    world_rotation: torch.Tensor,
    joints: torch.Tensor,
    joints_rest: torch.Tensor,
    grad_rotation: torch.Tensor | None,
    grad_world_rotation: torch.Tensor | None,
    grad_joints: torch.Tensor | None,
    grad_joints_rest: torch.Tensor | None,
    grad_transform_translation: torch.Tensor | None,
    parents: torch.Tensor,
    descendants: torch.Tensor,
    num_descendants: torch.Tensor,
    strategy: str,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients (global_orient, body_pose, betas) of the five outputs' (None: that output was unused)."""
    grads = (grad_rotation, grad_world_rotation, grad_joints, grad_joints_rest, grad_transform_translation)
    global_orient, body_pose = global_orient.contiguous(), body_pose.contiguous()  # the kernels read them dense
    grad_global_orient = torch.empty_like(global_orient)
    grad_body_pose = torch.empty_like(body_pose)
    likes = (rotation, world_rotation, joints, joints_rest, joints_rest)
    N, J = joints.shape[:2]
    if strategy == "per_joint":
        # Reads the gradients as they are; an absent one is flagged, never read.
        given = [
            g.contiguous() if g is not None else like.new_empty((1, 1) + like.shape[2:])
            for g, like in zip(grads, likes, strict=True)
        ]
        flags = [int(g is not None) for g in grads]
        grad_rest = torch.empty_like(joints_rest)
        launch(
            pose_skeleton_parallel_backward_kernel,
            (N, J),
            inputs=[global_orient, body_pose, parents, descendants, num_descendants, world_rotation, joints,
                    joints_rest, *given, *flags],
            outputs=[grad_global_orient, grad_body_pose, grad_rest],
            like=global_orient,
        )  # fmt: skip
        # Jr = template + shapedirs betas: the betas' gradient is one small matmul.
        grad_betas = grad_rest.reshape(N, -1) @ joint_shapedirs.reshape(J * 3, -1)
        return grad_global_orient, grad_body_pose, grad_betas

    # The per-frame kernel accumulates into the output gradients: give it fresh contiguous
    # copies (zeros where an output got no gradient).
    def writable(grad, like):
        return torch.zeros_like(like) if grad is None else grad.clone(memory_format=torch.contiguous_format)

    g_rot, g_world, g_joints, g_rest, g_trans = (writable(g, like) for g, like in zip(grads, likes, strict=True))
    grad_betas = global_orient.new_empty(N, joint_shapedirs.shape[2])
    forward = [global_orient, body_pose, joint_shapedirs, parents, rotation, world_rotation, joints_rest]
    launch(
        pose_skeleton_backward_kernel,
        N,
        # the output gradients are inputs the kernel sums into in place (leaves first)
        inputs=[*forward, g_trans, g_rot, g_world, g_joints, g_rest],
        outputs=[grad_global_orient, grad_body_pose, grad_betas],
        like=global_orient,
    )
    return grad_global_orient, grad_body_pose, grad_betas


@pose_skeleton_backward_op.register_fake
def _(global_orient, body_pose, joint_shapedirs, *rest):
    betas = global_orient.new_empty(global_orient.shape[0], joint_shapedirs.shape[2])
    return torch.empty_like(global_orient), torch.empty_like(body_pose), betas


def _setup_pose_skeleton(ctx, inputs, output) -> None:
    global_orient, body_pose, _, _, joint_shapedirs, parents, _, _, descendants, num_descendants, strategy = inputs
    rotation, world_rotation, joints, joints_rest, _ = output
    ctx.save_for_backward(
        global_orient, body_pose, joint_shapedirs, rotation, world_rotation, joints, joints_rest, parents,
        descendants, num_descendants,
    )  # fmt: skip
    ctx.strategy = strategy
    # Outputs nobody used get None, not autograd's materialised zeros: the backward makes
    # what it needs itself, without a copy.
    ctx.set_materialize_grads(False)


def _pose_skeleton_grad(ctx, *grads):
    *saved, parents, descendants, num_descendants = ctx.saved_tensors
    g = pose_skeleton_backward_op(*saved, *grads, parents, descendants, num_descendants, ctx.strategy)
    return (*g, None, None, None, None, None, None, None, None)


pose_skeleton_op.register_autograd(_pose_skeleton_grad, setup_context=_setup_pose_skeleton)


def _by_vertex(kernel, points, weight_joint, weight, rotation, translation) -> torch.Tensor:
    """(N, K, 3) from (N, K, 3) points: a thread per (frame, point) over that point's weights.

    The skinning kernel and its points' backward (the transposed blend) share this layout.
    """
    points = points.contiguous()
    out = torch.empty_like(points)
    rotation, translation = rotation.contiguous(), translation.contiguous()
    inputs = [points, weight_joint, weight, rotation, translation]
    launch(kernel, points.shape[:2], inputs=inputs, outputs=[out], like=points)
    return out


@torch.library.custom_op("coin_warp::skin", mutates_args=())
def skin_op(
    points_rest: torch.Tensor,
    transform_rotation: torch.Tensor,
    transform_translation: torch.Tensor,
    weight_joint: torch.Tensor,
    weight: torch.Tensor,
    entry_vertex: torch.Tensor,
    entry_weight: torch.Tensor,
    chunk_joint: torch.Tensor,
    chunk_start: torch.Tensor,
    chunk_end: torch.Tensor,
) -> torch.Tensor:
    """Linear blend skinning of (N, K, 3) points by (N, J, 3, 3), (N, J, 3) transforms (``SkinningLayout``'s tables)."""
    return _by_vertex(skin_kernel, points_rest, weight_joint, weight, transform_rotation, transform_translation)


@skin_op.register_fake
def _(points_rest, *rest):
    return torch.empty_like(points_rest)


@torch.library.custom_op("coin_warp::skin_backward_points", mutates_args=())
def skin_backward_points_op(
    grad_points: torch.Tensor,
    weight_joint: torch.Tensor,
    weight: torch.Tensor,
    transform_rotation: torch.Tensor,
    transform_translation: torch.Tensor,
) -> torch.Tensor:
    """The rest points' gradient of the skinned points' ``grad_points``."""
    return _by_vertex(
        skin_backward_points_kernel, grad_points, weight_joint, weight, transform_rotation, transform_translation
    )


@skin_backward_points_op.register_fake
def _(grad_points, *rest):
    return torch.empty_like(grad_points)


@torch.library.custom_op("coin_warp::skin_backward_transforms", mutates_args=())
def skin_backward_transforms_op(
    grad_points: torch.Tensor,
    points_rest: torch.Tensor,
    transform_rotation: torch.Tensor,
    entry_vertex: torch.Tensor,
    entry_weight: torch.Tensor,
    chunk_joint: torch.Tensor,
    chunk_start: torch.Tensor,
    chunk_end: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The transforms' gradients (rotation, translation) of the skinned points' ``grad_points``."""
    grad_points = grad_points.contiguous()
    grad_rotation = torch.zeros_like(transform_rotation)
    grad_translation = transform_rotation.new_zeros(transform_rotation.shape[:-1])
    launch(
        skin_backward_transforms_kernel,
        (points_rest.shape[0], chunk_joint.shape[0]),
        inputs=[grad_points, points_rest, entry_vertex, entry_weight, chunk_joint, chunk_start, chunk_end],
        accumulators=[grad_rotation, grad_translation],  # one atomic add per chunk
        like=points_rest,
    )
    return grad_rotation, grad_translation


@skin_backward_transforms_op.register_fake
def _(grad_points, points_rest, transform_rotation, *rest):
    return torch.empty_like(transform_rotation), transform_rotation.new_empty(transform_rotation.shape[:-1])


def _setup_skin(ctx, inputs, output) -> None:
    points_rest, rotation, translation, *tables = inputs
    ctx.save_for_backward(points_rest.contiguous(), rotation.contiguous(), translation.contiguous(), *tables)


def _skin_grad(ctx, grad_points):
    points_rest, rotation, translation, weight_joint, weight, *entries = ctx.saved_tensors
    grad_points_rest = grad_rotation = grad_translation = None
    if ctx.needs_input_grad[0]:
        grad_points_rest = skin_backward_points_op(grad_points, weight_joint, weight, rotation, translation)
    if ctx.needs_input_grad[1] or ctx.needs_input_grad[2]:
        grad_rotation, grad_translation = skin_backward_transforms_op(grad_points, points_rest, rotation, *entries)
    return grad_points_rest, grad_rotation, grad_translation, *([None] * 7)


skin_op.register_autograd(_skin_grad, setup_context=_setup_skin)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle [rad] -> (..., 3, 3) rotation matrices (Warp kernel, differentiable)."""
    return _AxisAngleToMatrix.apply(axis_angle)


def pose_skeleton(
    global_orient: torch.Tensor,
    body_pose: torch.Tensor,
    betas: torch.Tensor,
    joint_template: torch.Tensor,
    joint_shapedirs: torch.Tensor,
    parents: torch.Tensor,
    *,
    strategy: str | None = None,
    tree: KinematicTree | None = None,
):
    """Shape and pose the skeleton in one Warp kernel (same contract as the torch backend's).

    Args:
        global_orient: (N, 3) root axis-angle [rad]; body_pose: (N, J-1, 3) [rad];
        betas: (N, B); joint_template: (J, 3) [m]; joint_shapedirs: (J, 3, B) [m];
        parents: (J,) parent indices, -1 at the root (joint 0), parents before children.
        strategy: "per_frame" or "per_joint" threads (see STRATEGIES); default by device.
        tree: ``parents``' tables on this device, built beforehand (``kinematic_tree``); None:
            looked up or built here. A traced step passes them (``BodyModel.prepare_skeleton``):
            the cache's lookup would put guards on its weak references, some dead by then.

    Returns:
        rotations (N, J, 3, 3) local, world_rotations (N, J, 3, 3), joints (N, J, 3) [m],
        joints_rest (N, J, 3) [m], transform_translation (N, J, 3) = joints - Rw joints_rest [m].
        Differentiable in global_orient, body_pose and betas.
    """
    device = global_orient.device
    strategy = strategy or default_strategy(device)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: expected one of {STRATEGIES}, got {strategy!r}")
    if tree is None:
        tree = kinematic_tree(parents, device)
    template, shapedirs = joint_template.contiguous(), joint_shapedirs.contiguous()
    return pose_skeleton_op(global_orient, body_pose, betas, template, shapedirs, *tree.tables(), strategy)


def skin_points(
    points_rest: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor, layout: SkinningLayout
) -> torch.Tensor:
    """Linear blend skinning of (N, K, 3) points by per-joint transforms (N, J, 3, 3), (N, J, 3)."""
    return skin_op(points_rest, rotations, translations, *layout.tables())


def skin(source, v_posed, rotations, translations) -> torch.Tensor:
    """Skin the vertices of ``source`` (a BodyModel's mesh or a VertexSubset): the backend hook."""
    return skin_points(v_posed, rotations, translations, skinning_layout(source))


def skinning_layout(source) -> SkinningLayout:
    """The skinning layout of ``source.lbs_weights``, built once per source and device."""
    weights = source.lbs_weights
    cached = getattr(source, "_warp_skinning_layout", None)
    if cached is not None and torch.compiler.is_compiling() and cached[0][:2] == (weights.device, weights.dtype):
        return cached[1]  # built by an eager call; its data-pointer check cannot be traced
    return _build_skinning_layout(source, weights, cached)


@torch.compiler.disable
def _build_skinning_layout(source, weights: torch.Tensor, cached) -> SkinningLayout:
    # Never traced: a layout built inside a compiled step would be that graph's output, which a
    # CUDA-graph replay (compile "cudagraphs", "reduce-overhead") overwrites at the next step.
    key = (weights.device, weights.dtype, weights.data_ptr())
    if cached is None or cached[0] != key:
        cached = (key, SkinningLayout.from_dense(weights))
        source._warp_skinning_layout = cached
    return cached[1]
