"""Body-model kernels: Rodrigues, forward kinematics and linear blend skinning.

Each has a hand-written backward kernel: Warp's automatic adjoint would not replay the
24-joint loops (WARP-NOTES) and would turn skinning's gathers into atomics on every read.
All kernels are generic over float32/float64.  Shapes: N frames, J = 24 joints, K skinned
vertices, W weights per vertex (the most any vertex has: exact, not truncated).

The bridges at the bottom (``axis_angle_to_matrix``, ``forward_kinematics``, ``skin``) have
the signatures of the torch reference backend (coin_warp.body.model._TorchOps).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import warp as wp

from coin_warp.warp_runtime import init_warp, overload_for_floats, to_warp, torch_stream_scope, warp_device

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
    """a = sin t / t, b = (1 - cos t) / t^2 and c = a'/t, d = b'/t for t^2 = |r|^2.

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


@wp.kernel
def axis_angle_to_matrix_kernel(
    axis_angle: wp.array(dtype=Any),  # (M,) vec3 axis-angle [rad]
    # outputs
    rotation: wp.array(dtype=Any),  # (M,) mat33
):
    i = wp.tid()
    r = axis_angle[i]
    a, b, c, d = rodrigues_coefficients(wp.dot(r, r))
    K = wp.skew(r)
    rotation[i] = wp.identity(n=3, dtype=type(r[0])) + a * K + b * (K * K)


@wp.kernel
def axis_angle_to_matrix_backward_kernel(
    axis_angle: wp.array(dtype=Any),  # (M,) vec3
    grad_rotation: wp.array(dtype=Any),  # (M,) mat33 dL/dR
    # outputs
    grad_axis_angle: wp.array(dtype=Any),  # (M,) vec3 dL/dr
):
    # R = I + aK + bK^2  =>  dL/dr = a vee(G) - b (vee(GK) + vee(KG)) + r (c <G,K> + d <G,K^2>)
    i = wp.tid()
    r = axis_angle[i]
    G = grad_rotation[i]
    a, b, c, d = rodrigues_coefficients(wp.dot(r, r))
    K = wp.skew(r)
    K2 = K * K
    g_k = wp.ddot(G, K)
    g_k2 = wp.ddot(G, K2)
    grad_axis_angle[i] = (
        a * vee_antisymmetric(G) - b * (vee_antisymmetric(G * K) + vee_antisymmetric(K * G)) + r * (c * g_k + d * g_k2)
    )


_axis_angle_to_matrix = overload_for_floats(axis_angle_to_matrix_kernel, {"axis_angle": ("v", 1), "rotation": ("m", 1)})
_axis_angle_to_matrix_backward = overload_for_floats(
    axis_angle_to_matrix_backward_kernel,
    {"axis_angle": ("v", 1), "grad_rotation": ("m", 1), "grad_axis_angle": ("v", 1)},
)


# --------------------------------------------------------------------------- kinematics
@wp.kernel
def forward_kinematics_kernel(
    rotation: wp.array2d(dtype=Any),  # (N, J) mat33 local rotations
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3 rest joints [m]
    parents: wp.array(dtype=wp.int32),  # (J,) parents before children, -1 at the root
    # outputs
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    joints: wp.array2d(dtype=Any),  # (N, J) vec3 posed joints [m]
):
    # One thread per frame walks the tree root-first; a parent's result is in its output slot.
    n = wp.tid()
    world_rotation[n, 0] = rotation[n, 0]
    joints[n, 0] = joints_rest[n, 0]
    for j in range(1, parents.shape[0]):
        p = parents[j]
        Rp = world_rotation[n, p]
        joints[n, j] = joints[n, p] + Rp * (joints_rest[n, j] - joints_rest[n, p])
        world_rotation[n, j] = Rp * rotation[n, j]


@wp.kernel
def forward_kinematics_backward_kernel(
    rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3
    parents: wp.array(dtype=wp.int32),  # (J,)
    world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33 from the forward pass
    grad_world_rotation: wp.array2d(dtype=Any),  # (N, J) mat33 dL/dRw, overwritten: accumulator
    grad_joints: wp.array2d(dtype=Any),  # (N, J) vec3 dL/dJ, overwritten: accumulator
    # outputs
    grad_rotation: wp.array2d(dtype=Any),  # (N, J) mat33
    grad_joints_rest: wp.array2d(dtype=Any),  # (N, J) vec3, zero on entry
):
    # Leaves-first: when joint j is reached, all its children have added into its accumulators.
    #   J_j = J_p + Rw_p (Jr_j - Jr_p)      Rw_j = Rw_p R_j
    n = wp.tid()
    for j in range(parents.shape[0] - 1, 0, -1):
        p = parents[j]
        Rp = world_rotation[n, p]
        gJ = grad_joints[n, j]
        gRw = grad_world_rotation[n, j]
        offset = joints_rest[n, j] - joints_rest[n, p]
        g_offset = wp.transpose(Rp) * gJ
        grad_joints[n, p] = grad_joints[n, p] + gJ
        grad_world_rotation[n, p] = grad_world_rotation[n, p] + wp.outer(gJ, offset) + gRw * wp.transpose(rotation[n, j])
        grad_rotation[n, j] = wp.transpose(Rp) * gRw
        grad_joints_rest[n, j] = grad_joints_rest[n, j] + g_offset
        grad_joints_rest[n, p] = grad_joints_rest[n, p] - g_offset
    grad_rotation[n, 0] = grad_world_rotation[n, 0]
    grad_joints_rest[n, 0] = grad_joints_rest[n, 0] + grad_joints[n, 0]


_forward_kinematics = overload_for_floats(
    forward_kinematics_kernel,
    {"rotation": ("m", 2), "joints_rest": ("v", 2), "world_rotation": ("m", 2), "joints": ("v", 2)},
)
_forward_kinematics_backward = overload_for_floats(
    forward_kinematics_backward_kernel,
    {
        "rotation": ("m", 2),
        "joints_rest": ("v", 2),
        "world_rotation": ("m", 2),
        "grad_world_rotation": ("m", 2),
        "grad_joints": ("v", 2),
        "grad_rotation": ("m", 2),
        "grad_joints_rest": ("v", 2),
    },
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
    # outputs
    grad_rotation: wp.array2d(dtype=Any),  # (N, J) mat33, zero on entry
    grad_translation: wp.array2d(dtype=Any),  # (N, J) vec3, zero on entry
):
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


_skin_weights_signature = {"weight": ("s", 2), "transform_rotation": ("m", 2), "transform_translation": ("v", 2)}
_skin = overload_for_floats(skin_kernel, {"points_rest": ("v", 2), "points": ("v", 2), **_skin_weights_signature})
_skin_backward_points = overload_for_floats(
    skin_backward_points_kernel, {"grad_points": ("v", 2), "grad_points_rest": ("v", 2), **_skin_weights_signature}
)
_skin_backward_transforms = overload_for_floats(
    skin_backward_transforms_kernel,
    {
        "grad_points": ("v", 2),
        "points_rest": ("v", 2),
        "entry_weight": ("s", 1),
        "grad_rotation": ("m", 2),
        "grad_translation": ("v", 2),
    },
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

    @staticmethod
    def from_dense(weights: torch.Tensor) -> "SkinningLayout":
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
        rotation = torch.empty(flat.shape[0], 3, 3, dtype=flat.dtype, device=flat.device)
        if flat.shape[0]:
            with torch_stream_scope(flat.device):
                wp.launch(
                    _axis_angle_to_matrix[flat.dtype],
                    dim=flat.shape[0],
                    inputs=[to_warp(flat, "v")],
                    outputs=[to_warp(rotation, "m")],
                    device=warp_device(flat.device),
                )
        ctx.save_for_backward(flat)
        ctx.input_shape = axis_angle.shape
        return rotation.reshape(axis_angle.shape[:-1] + (3, 3))

    @staticmethod
    def backward(ctx, grad_rotation):
        (flat,) = ctx.saved_tensors
        grad_rotation = grad_rotation.reshape(-1, 3, 3).contiguous()
        grad = torch.empty_like(flat)
        if flat.shape[0]:
            with torch_stream_scope(flat.device):
                wp.launch(
                    _axis_angle_to_matrix_backward[flat.dtype],
                    dim=flat.shape[0],
                    inputs=[to_warp(flat, "v"), to_warp(grad_rotation, "m")],
                    outputs=[to_warp(grad, "v")],
                    device=warp_device(flat.device),
                )
        return grad.reshape(ctx.input_shape)


class _ForwardKinematics(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rotation, joints_rest, parents_i32):
        rotation = rotation.detach().contiguous()
        joints_rest = joints_rest.detach().contiguous()
        N, J = rotation.shape[:2]
        world_rotation = torch.empty_like(rotation)
        joints = torch.empty_like(joints_rest)
        with torch_stream_scope(rotation.device):
            wp.launch(
                _forward_kinematics[rotation.dtype],
                dim=N,
                inputs=[to_warp(rotation, "m"), to_warp(joints_rest, "v"), to_warp(parents_i32, "s")],
                outputs=[to_warp(world_rotation, "m"), to_warp(joints, "v")],
                device=warp_device(rotation.device),
            )
        ctx.save_for_backward(rotation, joints_rest, parents_i32, world_rotation)
        ctx.mark_non_differentiable(parents_i32)
        return joints, world_rotation

    @staticmethod
    def backward(ctx, grad_joints, grad_world_rotation):
        rotation, joints_rest, parents_i32, world_rotation = ctx.saved_tensors
        # The kernel accumulates children's gradients into these in place: give it copies.
        grad_joints = torch.zeros_like(joints_rest) if grad_joints is None else grad_joints.contiguous().clone()
        grad_world_rotation = (
            torch.zeros_like(rotation) if grad_world_rotation is None else grad_world_rotation.contiguous().clone()
        )
        grad_rotation = torch.empty_like(rotation)
        grad_joints_rest = torch.zeros_like(joints_rest)
        with torch_stream_scope(rotation.device):
            wp.launch(
                _forward_kinematics_backward[rotation.dtype],
                dim=rotation.shape[0],
                inputs=[
                    to_warp(rotation, "m"),
                    to_warp(joints_rest, "v"),
                    to_warp(parents_i32, "s"),
                    to_warp(world_rotation, "m"),
                    to_warp(grad_world_rotation, "m"),
                    to_warp(grad_joints, "v"),
                ],
                outputs=[to_warp(grad_rotation, "m"), to_warp(grad_joints_rest, "v")],
                device=warp_device(rotation.device),
            )
        return grad_rotation, grad_joints_rest, None


class _Skin(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points_rest, transform_rotation, transform_translation, layout: SkinningLayout):
        points_rest = points_rest.detach().contiguous()
        transform_rotation = transform_rotation.detach().contiguous()
        transform_translation = transform_translation.detach().contiguous()
        N, K = points_rest.shape[:2]
        points = torch.empty_like(points_rest)
        with torch_stream_scope(points_rest.device):
            wp.launch(
                _skin[points_rest.dtype],
                dim=(N, K),
                inputs=[
                    to_warp(points_rest, "v"),
                    to_warp(layout.weight_joint, "s"),
                    to_warp(layout.weight, "s"),
                    to_warp(transform_rotation, "m"),
                    to_warp(transform_translation, "v"),
                ],
                outputs=[to_warp(points, "v")],
                device=warp_device(points_rest.device),
            )
        ctx.layout = layout
        ctx.save_for_backward(points_rest, transform_rotation, transform_translation)
        return points

    @staticmethod
    def backward(ctx, grad_points):
        points_rest, transform_rotation, transform_translation = ctx.saved_tensors
        layout: SkinningLayout = ctx.layout
        grad_points = grad_points.contiguous()
        N, K = points_rest.shape[:2]
        device = warp_device(points_rest.device)
        grad_points_rest = grad_rotation = grad_translation = None
        with torch_stream_scope(points_rest.device):
            if ctx.needs_input_grad[0]:
                grad_points_rest = torch.empty_like(points_rest)
                wp.launch(
                    _skin_backward_points[points_rest.dtype],
                    dim=(N, K),
                    inputs=[
                        to_warp(grad_points, "v"),
                        to_warp(layout.weight_joint, "s"),
                        to_warp(layout.weight, "s"),
                        to_warp(transform_rotation, "m"),
                        to_warp(transform_translation, "v"),
                    ],
                    outputs=[to_warp(grad_points_rest, "v")],
                    device=device,
                )
            if ctx.needs_input_grad[1] or ctx.needs_input_grad[2]:
                grad_rotation = torch.zeros_like(transform_rotation)
                grad_translation = torch.zeros_like(transform_translation)
                wp.launch(
                    _skin_backward_transforms[points_rest.dtype],
                    dim=(N, layout.chunk_joint.shape[0]),
                    inputs=[
                        to_warp(grad_points, "v"),
                        to_warp(points_rest, "v"),
                        to_warp(layout.entry_vertex, "s"),
                        to_warp(layout.entry_weight, "s"),
                        to_warp(layout.chunk_joint, "s"),
                        to_warp(layout.chunk_start, "s"),
                        to_warp(layout.chunk_end, "s"),
                    ],
                    outputs=[to_warp(grad_rotation, "m"), to_warp(grad_translation, "v")],
                    device=device,
                )
        return grad_points_rest, grad_rotation, grad_translation, None


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle [rad] -> (..., 3, 3) rotation matrices (Warp kernel, differentiable)."""
    return _AxisAngleToMatrix.apply(axis_angle)


def forward_kinematics(
    rotations: torch.Tensor, joints_rest: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp forward kinematics; same contract as coin_warp.body.reference.forward_kinematics.

    Args:
        rotations: (N, J, 3, 3) local rotations; joints_rest: (N, J, 3) [m];
        parents: (J,) parent indices, -1 at the root, parents before children.
    Returns:
        joints (N, J, 3) [m] and world_rotations (N, J, 3, 3).
    """
    parents_i32 = parents.to(device=rotations.device, dtype=torch.int32)
    return _ForwardKinematics.apply(rotations, joints_rest, parents_i32)


def skin_points(points_rest: torch.Tensor, transforms: torch.Tensor, layout: SkinningLayout) -> torch.Tensor:
    """Linear blend skinning of (N, K, 3) points by (N, J, 3, 4) transforms with ``layout``'s weights."""
    return _Skin.apply(points_rest, transforms[..., :3], transforms[..., 3], layout)


def skin(model, v_posed: torch.Tensor, transforms: torch.Tensor, vertex_ids: torch.Tensor | None) -> torch.Tensor:
    """Skin a body model's mesh (or the vertices ``vertex_ids``): the BodyModel backend hook."""
    return skin_points(v_posed, transforms, skinning_layout(model, vertex_ids))


def skinning_layout(model, vertex_ids: torch.Tensor | None) -> SkinningLayout:
    """The model's skinning layout for its whole mesh (built once) or for a vertex subset."""
    if vertex_ids is not None:
        return SkinningLayout.from_dense(model.lbs_weights[vertex_ids])
    key = (model.lbs_weights.device, model.lbs_weights.dtype, model.lbs_weights.data_ptr())
    cached = getattr(model, "_warp_skinning_layout", None)
    if cached is None or cached[0] != key:
        cached = (key, SkinningLayout.from_dense(model.lbs_weights))
        model._warp_skinning_layout = cached
    return cached[1]
