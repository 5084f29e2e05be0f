"""L_HSR: the human-scene relation loss (COIN, Sec. 3.3, Eq. 8).

SLAM scene points that SLAM did not see in a frame but that project onto the person were
hidden by the person, so they must lie behind the body. With the scene points P (SLAM
units), the SLAM camera of frame i (camera-to-world R_i, centre c_i, SLAM units) and the
scale s, a point's camera-space position and depth are

    T_i(p) = s R_i^T (p - c_i),        z_ip = s r3_i . (p - c_i)     (r3_i: R_i's 3rd column)

and with j_i(p) the joint whose 2D projection is nearest to p's projection,

    L_HSR = -(1/|P|) sum_i sum_p min(0, z_ip - z_{i, j_i(p)}) [p unseen in i, p on the person]
          =  (1/|P|) sum_i sum_{p active} (z_{i, j_i(p)} - z_ip)

where "active" means: unseen in frame i, in front of the camera (z_ip >= near), projecting
into the person's region, and in front of its nearest joint (z_ip < z_ij). The selection
(visibility, region, nearest joint, activity) is piecewise constant in the inputs, so the
loss is linear in them between switches:

    L_HSR = (1/|P|) [ sum_ij n_ij z_ij  -  s sum_i r3_i . S_i ]

with n_ij the number of active points of frame i whose nearest joint is j and
S_i = sum_{active p} (p - c_i). The Warp kernel computes only these statistics (one
thread per (frame, lane of points), each owning its partial counts and sums: no atomics,
no T x P x J tensor, deterministic); torch evaluates the line above, so autograd gives the
exact gradients w.r.t. s, the camera (R_i through r3_i, c_i through S_i) and the joints'
depths z_ij, and no backward kernel over T x P is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import warp as wp

from coin_warp.kernels.launching import check_float_like, element_kinds, launch
from coin_warp.validate import InputError, check_tensor

# No gradient flows through the kernel (see above): don't compile Warp's adjoints.
wp.set_module_options({"enable_backward": False})

# A joint that cannot be projected (at or behind the camera) is moved this far away in the
# image so that it is never the nearest joint and never widens the person's box.
_FAR_PX = wp.constant(1.0e30)


@wp.kernel
def hsr_statistics(
    points: wp.array(dtype=Any),  # (P,) vec3 scene points [SLAM units]
    rot_c2w: wp.array(dtype=Any),  # (T,) mat33 SLAM camera-to-world rotations
    centre: wp.array(dtype=Any),  # (T,) vec3 SLAM camera centres [SLAM units]
    scale: wp.array(dtype=Any),  # (1,) s [m per SLAM unit]
    intrinsics: wp.array2d(dtype=Any),  # (T, 4) fx, fy, cx, cy [px]
    joints_uv: wp.array3d(dtype=Any),  # (T, J, 2) projected joints [px] (far away if unprojectable)
    joints_z: wp.array2d(dtype=Any),  # (T, J) joint depths [m]
    seen: wp.array2d(dtype=wp.uint8),  # (T, P) 1 where SLAM saw the point in the frame
    box: wp.array2d(dtype=Any),  # (T, 4) person region x0, y0, x1, y1 [px] (empty: x1 < x0)
    mask: wp.array3d(dtype=wp.uint8),  # (T, H, W) person mask, read when use_mask != 0
    use_mask: int,
    near: Any,  # [m]
    # outputs
    offsets: wp.array2d(dtype=Any),  # (T, L) vec3 sum of (p - c_i) over active points
    # accumulators, zero on entry
    counts: wp.array3d(dtype=wp.int32),  # (T, L, J) active points per nearest joint
):
    """Per (frame, lane): how many scene points hide each joint, and the sum of their offsets from the camera."""
    i, lane = wp.tid()
    lanes = counts.shape[1]
    s = scale[0]
    # its rows are the camera's axes in the world: T_i(p) = s R_i^T q, depth first (most points stop there)
    world_to_camera = wp.transpose(rot_c2w[i])
    c = centre[i]
    fx = intrinsics[i, 0]
    fy = intrinsics[i, 1]
    cx = intrinsics[i, 2]
    cy = intrinsics[i, 3]
    x0 = box[i, 0]
    y0 = box[i, 1]
    x1 = box[i, 2]
    y1 = box[i, 3]
    total = type(c)()
    for p in range(lane, points.shape[0], lanes):
        if seen[i, p] != wp.uint8(0):
            continue
        q = points[p] - c
        z = s * wp.dot(world_to_camera[2], q)
        if z < near:
            continue
        u = fx * (s * wp.dot(world_to_camera[0], q)) / z + cx
        v = fy * (s * wp.dot(world_to_camera[1], q)) / z + cy
        if use_mask != 0:
            col = int(wp.floor(u))
            row = int(wp.floor(v))
            if col < 0 or row < 0 or col >= mask.shape[2] or row >= mask.shape[1]:
                continue
            if mask[i, row, col] == wp.uint8(0):
                continue
        elif u < x0 or u > x1 or v < y0 or v > y1:
            continue
        # the joint with the nearest 2D projection (first one on ties)
        best = int(0)
        best_d2 = type(s)(_FAR_PX)
        for j in range(joints_uv.shape[1]):
            du = u - joints_uv[i, j, 0]
            dv = v - joints_uv[i, j, 1]
            d2 = du * du + dv * dv
            if d2 < best_d2:
                best_d2 = d2
                best = j
        if z < joints_z[i, best]:
            # this thread owns counts[i, lane, :]: a plain read-modify-write, not an atomic
            counts[i, lane, best] = counts[i, lane, best] + 1
            total = total + q
    offsets[i, lane] = total


element_kinds(hsr_statistics, points="v", rot_c2w="m", centre="v", offsets="v")


# The statistics kernel as a PyTorch custom operator (torch.library): one opaque op with a
# shape-only fake implementation, so torch.compile traces L_HSR without a graph break. Nothing
# is differentiated through it (its inputs are constants of the loss's torch expression).
@torch.library.custom_op("coin_warp::hsr_statistics", mutates_args=())
def hsr_statistics_op(
    points: torch.Tensor,
    rot_c2w: torch.Tensor,
    centre: torch.Tensor,
    scale: torch.Tensor,
    intrinsics: torch.Tensor,
    joints_uv: torch.Tensor,
    joints_z: torch.Tensor,
    seen: torch.Tensor,
    box: torch.Tensor,
    mask: torch.Tensor,
    use_mask: bool,
    near: float,
    lanes: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(T, lanes, J) int32 counts of hiding points per nearest joint and (T, lanes, 3) sums of their offsets."""
    n, nj = joints_z.shape
    counts = torch.zeros(n, lanes, nj, dtype=torch.int32, device=points.device)
    offsets = torch.empty(n, lanes, 3, dtype=points.dtype, device=points.device)
    launch(
        hsr_statistics,
        (n, lanes),
        inputs=[points, rot_c2w, centre, scale, intrinsics, joints_uv, joints_z, seen, box, mask, int(use_mask), near],
        outputs=[offsets],
        accumulators=[counts],  # a thread's own counts[i, lane, :]: read-modify-write
        like=points,
    )
    return counts, offsets


@hsr_statistics_op.register_fake
def _(points, rot_c2w, centre, scale, intrinsics, joints_uv, joints_z, *rest):
    lanes = rest[-1]
    n, nj = joints_z.shape
    return joints_z.new_empty(n, lanes, nj, dtype=torch.int32), points.new_empty(n, lanes, 3)


def intrinsics_vector(K: torch.Tensor, frames: tuple[int, ...], *, finite: bool = True) -> torch.Tensor:
    """(N, 4) ``fx, fy, cx, cy`` from a shared (3, 3) or per-frame (*frames, 3, 3) zero-skew matrix."""
    n = math.prod(frames)
    if K.dim() == 2:
        check_tensor("K", K, (3, 3), finite=finite)
        K = K.expand(n, 3, 3)
    else:
        check_tensor("K", K, (*frames, 3, 3), finite=finite)
        K = K.reshape(n, 3, 3)
    vec = torch.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]], dim=-1)
    return vec.detach().contiguous()


def project_joints(
    joints_cam: torch.Tensor, intrinsics: torch.Tensor, near: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(T, J, 2) pixel projections of camera-space joints (far away where z < near) and (T, J) validity."""
    z = joints_cam[..., 2]
    valid = z >= near
    f = intrinsics[:, None, 0:2]
    c = intrinsics[:, None, 2:4]
    uv = f * joints_cam[..., :2] / z.clamp(min=near).unsqueeze(-1) + c
    uv = torch.where(valid.unsqueeze(-1), uv, torch.full_like(uv, _FAR_PX))
    return uv, valid


def boxes_from_points(uv: torch.Tensor, valid: torch.Tensor, margin: float) -> torch.Tensor:
    """(T, 4) boxes x0, y0, x1, y1 around the valid 2D points, grown by ``margin`` x size per side.

    A frame with no valid point gets an empty box (x1 < x0).

    Args:
        uv: (T, K, 2) image points [px].
        valid: (T, K) which points count.
        margin: growth of each side as a fraction of the box's width (x) or height (y).
    """
    inf = torch.full((), float("inf"), dtype=uv.dtype, device=uv.device)  # a device fill, no host copy
    lo = torch.where(valid.unsqueeze(-1), uv, inf).amin(dim=1)
    hi = torch.where(valid.unsqueeze(-1), uv, -inf).amax(dim=1)
    any_valid = valid.any(dim=1, keepdim=True)
    size = (hi - lo).clamp(min=0)
    lo = torch.where(any_valid, lo - margin * size, torch.ones_like(lo))
    hi = torch.where(any_valid, hi + margin * size, torch.zeros_like(hi))
    return torch.cat([lo, hi], dim=-1)


def clip_boxes(box: torch.Tensor, intrinsics: torch.Tensor, image_size: tuple[float, float] | None) -> torch.Tensor:
    """(T, 4) boxes clipped to [0, W] x [0, H]; W, H from ``image_size`` or 2 (cx, cy) per frame."""
    if image_size is not None:
        if len(image_size) != 2 or min(image_size) <= 0:
            raise InputError(f"image_size: expected (W, H) > 0, got {image_size}")
        # Clamped by Python numbers, not a tensor made here: a tensor built on the host inside
        # a compiled step keeps CUDA graphs from capturing it (FitConfig.compile).
        width, height = float(image_size[0]), float(image_size[1])
        lo = box[:, 0:2].clamp(min=0.0)
        hi = torch.stack([box[:, 2].clamp(max=width), box[:, 3].clamp(max=height)], dim=-1)
        return torch.cat([lo, hi], dim=-1)
    high = 2.0 * intrinsics[:, 2:4]
    lo = torch.maximum(box[:, 0:2], torch.zeros_like(high))
    hi = torch.minimum(box[:, 2:4], high)
    return torch.cat([lo, hi], dim=-1)


def keypoint_boxes(
    keypoints2d: torch.Tensor, conf: torch.Tensor, *, conf_threshold: float = 0.3, margin: float = 0.1
) -> torch.Tensor:
    """Person boxes from detected 2D keypoints: (T, K, 2) [px], (T, K) confidences -> (T, 4).

    Keypoints below ``conf_threshold`` are ignored; a frame without any gets an empty box
    (no person), which makes L_HSR skip it.
    """
    check_tensor("keypoints2d", keypoints2d, (None, None, 2))
    check_tensor("conf", conf, tuple(keypoints2d.shape[:2]))
    return boxes_from_points(keypoints2d.detach(), conf.detach() >= conf_threshold, margin)


def visibility_from_pairs(frames: torch.Tensor, points: torch.Tensor, num_frames: int, num_points: int) -> torch.Tensor:
    """Dense (T, P) uint8 "seen" array from a sparse list of (frame, point) observations.

    Args:
        frames: (M,) integer frame index of each observation.
        points: (M,) integer scene point index of each observation.
        num_frames: T.
        num_points: P.
    """
    frames = torch.as_tensor(frames)
    points = torch.as_tensor(points, device=frames.device)
    if frames.shape != points.shape or frames.dim() != 1:
        raise InputError(
            f"frames, points: expected two (M,) index tensors, got {tuple(frames.shape)} and {tuple(points.shape)}"
        )
    if frames.is_floating_point() or points.is_floating_point():
        raise InputError("frames, points: expected integer indices")
    if frames.numel() and (int(frames.min()) < 0 or int(frames.max()) >= num_frames):
        raise InputError(
            f"frames: expected indices in [0, {num_frames}), got [{int(frames.min())}, {int(frames.max())}]"
        )
    if points.numel() and (int(points.min()) < 0 or int(points.max()) >= num_points):
        raise InputError(
            f"points: expected indices in [0, {num_points}), got [{int(points.min())}, {int(points.max())}]"
        )
    seen = torch.zeros(num_frames, num_points, dtype=torch.uint8, device=frames.device)
    seen[frames.long(), points.long()] = 1
    return seen


def _as_bytes(name: str, x: torch.Tensor, shape: tuple, device: torch.device) -> torch.Tensor:
    """A bool/uint8 tensor on ``device`` as contiguous uint8 (bool is reinterpreted, not copied, when eager)."""
    check_tensor(name, x, shape, finite=False, floating=False)
    if x.device != device:
        raise InputError(f"{name}: expected a tensor on {device} (like the other inputs), got {x.device}")
    if x.dtype == torch.bool:
        # inductor cannot lower a bool tensor's view as uint8 (torch 2.13); traced, it copies
        return x.contiguous().to(torch.uint8) if torch.compiler.is_compiling() else x.contiguous().view(torch.uint8)
    if x.dtype != torch.uint8:
        raise InputError(f"{name}: expected a bool or uint8 tensor, got {x.dtype}")
    return x.contiguous()


# On CUDA, aim for about this many threads in all (roughly one wave on an H100: 132 SMs x
# 2048 threads), whatever the number of frames; the scratch (T x lanes x J counts) then
# stays near 25 MB.
_CUDA_THREADS = 262_144


def default_lanes(device: torch.device, num_frames: int, num_points: int) -> int:
    """Threads per frame of the L_HSR statistics kernel.

    1 on the CPU (Warp runs CPU kernels on one thread); on CUDA enough for about
    ``_CUDA_THREADS`` threads, between 32 and 1024 per frame and at most one per point.
    """
    if device.type == "cpu":
        return 1
    return max(1, min(num_points, 1024, max(32, _CUDA_THREADS // max(1, num_frames))))


def hsr_loss(
    points_slam: torch.Tensor,
    R_c2w: torch.Tensor,
    t_c2w: torch.Tensor,
    scale: torch.Tensor | float,
    joints_cam: torch.Tensor,
    K: torch.Tensor,
    seen: torch.Tensor,
    *,
    person_box: torch.Tensor | None = None,
    person_mask: torch.Tensor | None = None,
    frame_mask: torch.Tensor | None = None,
    box_margin: float = 0.1,
    image_size: tuple[float, float] | None = None,
    near: float = 0.05,
    lanes: int | None = None,
    check_values: bool = True,
) -> torch.Tensor:
    """L_HSR (formula in the module docstring), summed over frames and divided by |P|.

    Frame dimensions ``F`` may be ``(T,)`` or ``(B, T)`` (windows); they are flattened, the
    points are shared by all frames.

    The person's image region is, by default, the box around the projected joints of
    ``joints_cam`` grown by ``box_margin`` per side (joints sit inside the body, the surface
    reaches beyond them); ``person_box`` (e.g. ``keypoint_boxes`` of the detections) or a
    ``person_mask`` replace it.

    Args:
        points_slam: (P, 3) scene points [SLAM units]; a constant. P = 0 gives a zero loss.
        R_c2w: (*F, 3, 3) SLAM camera-to-world rotations.
        t_c2w: (*F, 3) SLAM camera centres [SLAM units].
        scale: s [m per SLAM unit], a positive scalar (tensor of shape () or (1,) to optimise it).
        joints_cam: (*F, J, 3) body joints in each frame's (metric, OpenCV) camera frame [m].
        K: (3, 3) shared or (*F, 3, 3) per-frame intrinsics (zero skew).
        seen: (*F, P) bool/uint8, true where SLAM observed the point in the frame (see
            ``visibility_from_pairs`` for a sparse list).
        person_box: optional (*F, 4) person boxes x0, y0, x1, y1 [px]; x1 < x0 means no person.
        person_mask: optional (*F, H, W) bool/uint8 person masks (pixel row v, column u).
        frame_mask: optional (*F,) bool, false on frames without a person (they add nothing).
        box_margin: growth of the default box per side, as a fraction of its size.
        image_size: (W, H) [px]; boxes are clipped to the image, since a point projecting
            outside it is unseen for want of a view, not for the person (default: twice the
            principal point, i.e. a centred principal point).
        near: scene points and joints with depth below this [m] are not projected.
        lanes: threads per frame (default: ``default_lanes``: 1 on CPU, 32-1024 on CUDA).
        check_values: also check finiteness and ranges (a device sync on CUDA).

    Returns:
        Scalar loss [m], differentiable w.r.t. scale, R_c2w, t_c2w and joints_cam.
    """
    stats = _statistics(
        points_slam,
        R_c2w,
        t_c2w,
        scale,
        joints_cam,
        K,
        seen,
        person_box=person_box,
        person_mask=person_mask,
        frame_mask=frame_mask,
        box_margin=box_margin,
        image_size=image_size,
        near=near,
        lanes=lanes,
        check_values=check_values,
    )
    if stats.active is None:
        # no scene point (or no joint): nothing can be hidden; a zero that keeps the graph
        return (stats.zj.sum() + stats.s.sum() + stats.rot.sum() + stats.centre.sum()) * 0.0
    # S_i depends on c_i: d S_i / d c_i = -n_i; this zero-valued term carries that gradient
    summed = stats.summed - stats.active.sum(dim=1, keepdim=True) * (stats.centre - stats.centre.detach())
    r3 = stats.rot[:, :, 2]
    return ((stats.active * stats.zj).sum() - stats.s.reshape(()) * (r3 * summed).sum()) / stats.num_points


def hsr_violations(
    points_slam: torch.Tensor,
    R_c2w: torch.Tensor,
    t_c2w: torch.Tensor,
    scale: torch.Tensor | float,
    joints_cam: torch.Tensor,
    K: torch.Tensor,
    seen: torch.Tensor,
    **options,
) -> int:
    """How many (frame, point) pairs L_HSR penalises at ``scale``.

    Those are the points hidden, on the person, in front of the camera and in front of their
    nearest joint.  Same arguments as ``hsr_loss`` (its keyword options included); no
    gradient.  The fitter's initial scale reads it.
    """
    with torch.no_grad():
        stats = _statistics(points_slam, R_c2w, t_c2w, scale, joints_cam, K, seen, **options)
    return 0 if stats.active is None else int(stats.active.sum())


@dataclass
class _Statistics:
    """What ``hsr_statistics`` gathers, with the flattened inputs the loss expression needs."""

    num_points: int
    rot: torch.Tensor  # (n, 3, 3)
    centre: torch.Tensor  # (n, 3)
    s: torch.Tensor  # (1,)
    zj: torch.Tensor  # (n, J) joint depths
    active: torch.Tensor | None  # (n, J) active points per nearest joint; None: no point or joint
    summed: torch.Tensor | None  # (n, 3) sum of (p - c_i) over active points


def _statistics(
    points_slam,
    R_c2w,
    t_c2w,
    scale,
    joints_cam,
    K,
    seen,
    *,
    person_box=None,
    person_mask=None,
    frame_mask=None,
    box_margin=0.1,
    image_size=None,
    near=0.05,
    lanes=None,
    check_values=True,
) -> _Statistics:
    """Check ``hsr_loss``'s inputs and run the statistics kernel (see the module docstring)."""
    if joints_cam.dim() < 3:
        raise InputError(f"joints_cam: expected shape (*F, J, 3), got {tuple(joints_cam.shape)}")
    frames = tuple(joints_cam.shape[:-2])
    nj = joints_cam.shape[-2]
    n = math.prod(frames)
    check_tensor("points_slam", points_slam, (None, 3), finite=check_values)
    npts = points_slam.shape[0]
    check_tensor("R_c2w", R_c2w, (*frames, 3, 3), finite=check_values)
    check_tensor("t_c2w", t_c2w, (*frames, 3), finite=check_values)
    check_tensor("joints_cam", joints_cam, (*frames, nj, 3), finite=check_values)
    like = joints_cam
    for name, x in (("points_slam", points_slam), ("R_c2w", R_c2w), ("t_c2w", t_c2w), ("K", K)):
        check_float_like(name, x, like)
    if not isinstance(scale, torch.Tensor):
        scale = torch.tensor(float(scale), dtype=like.dtype, device=like.device)
    if scale.numel() != 1:
        raise InputError(f"scale: expected a scalar, got shape {tuple(scale.shape)}")
    check_float_like("scale", scale, like)
    if check_values and float(scale.detach().reshape(())) <= 0:
        raise InputError(f"scale: expected a positive value, got {float(scale.detach().reshape(()))}")
    seen8 = _as_bytes("seen", seen, (*frames, npts), like.device).reshape(n, npts)
    if n == 0:
        raise InputError(f"joints_cam: expected at least one frame, got shape {tuple(joints_cam.shape)}")
    if person_box is not None and person_mask is not None:
        raise InputError("person_box, person_mask: expected at most one of them, got both")
    if near <= 0 or box_margin < 0:
        raise InputError(f"near, box_margin: expected near > 0 and box_margin >= 0, got {near}, {box_margin}")

    rot = R_c2w.reshape(n, 3, 3).contiguous()
    centre = t_c2w.reshape(n, 3).contiguous()
    s = scale.reshape(1)
    zj = joints_cam.reshape(n, nj, 3)[..., 2]
    if npts == 0 or nj == 0:
        return _Statistics(npts, rot, centre, s, zj, None, None)

    intr = intrinsics_vector(K, frames, finite=check_values)
    with torch.no_grad():
        uv, valid = project_joints(joints_cam.reshape(n, nj, 3).detach(), intr, near)
        if person_box is not None:
            check_tensor("person_box", person_box, (*frames, 4), finite=check_values)
            check_float_like("person_box", person_box, like)
            box = person_box.reshape(n, 4).detach().clone()
        else:
            box = boxes_from_points(uv, valid, box_margin)
        box = clip_boxes(box, intr, image_size)
        if person_mask is not None:
            if person_mask.dim() != len(frames) + 2:
                raise InputError(f"person_mask: expected shape (*F, H, W), got {tuple(person_mask.shape)}")
            mask = _as_bytes("person_mask", person_mask, (*frames, None, None), like.device)
            mask = mask.reshape(n, *person_mask.shape[-2:])
        else:
            mask = torch.zeros(1, 1, 1, dtype=torch.uint8, device=like.device)
        if frame_mask is not None:
            present = _as_bytes("frame_mask", frame_mask, frames, like.device).reshape(n).bool()
            # an empty box hides the frame in box mode; a cleared mask does it in mask mode
            empty = torch.ones_like(box)
            empty[:, 2:] = 0.0  # x0 = y0 = 1 > x1 = y1 = 0, built on the device (no host copy)
            box = torch.where(present.unsqueeze(1), box, empty)
            if person_mask is not None:
                mask = mask * present.view(n, 1, 1).to(torch.uint8)
        nl = lanes if lanes is not None else default_lanes(like.device, n, npts)
        if nl < 1:
            raise InputError(f"lanes: expected a positive thread count, got {nl}")
        counts, offsets = hsr_statistics_op(
            points_slam.detach().contiguous(),
            rot.detach(),
            centre.detach(),
            s.detach().contiguous(),
            intr,
            uv.contiguous(),
            zj.detach().contiguous(),
            seen8,
            box.contiguous(),
            mask,
            person_mask is not None,
            float(near),
            int(nl),
        )
        active = counts.sum(dim=1).to(like.dtype)  # (n, J)
        summed = offsets.sum(dim=1)  # (n, 3)
    return _Statistics(npts, rot, centre, s, zj, active, summed)
