"""Which scene points each frame saw: read from the SLAM tool's files, or estimated without the person.

L_HSR reads a point that SLAM did *not* see in a frame, yet projects onto the person, as a
point the person hid; so a visibility that marks every in-view point as seen gives it no
signal at all. Two sources, best first:

* ``read_observed_points``: the per-frame observations the SLAM tool kept (DROID-SLAM and
  DPVO know which frame's patch or depth pixel made each point). Layouts: docs/data.md.
* ``estimate_visibility``: from the cloud alone. A point is seen in frame t when it lies in
  front of the camera, inside the image, is the nearest scene point of its splat cell
  (depth-ordered splatting: a point hidden behind a nearer scene point is unseen), and does
  *not* project into the person's image region. The last rule is what an occlusion-aware
  SLAM map gives: behind the person nothing can be confirmed seen. The region is the
  detector's box or mask where the frame has one, else the box around the projected joints
  of the SMPL estimate grown by L_HSR's own margin (``kernels.scene.boxes_from_points``).
"""

from __future__ import annotations

import numpy as np

from coin_warp.data.synth.cameras import project, to_camera
from coin_warp.io.files import check_file
from coin_warp.io.npz import read_npz
from coin_warp.validate import InputError

INDEX_LIMIT = np.iinfo(np.int32).max  # bundles store point indices as int32
DEFAULT_BOX_MARGIN = 0.1  # L_HSR's default growth of the joints' box (kernels.scene.hsr_loss)


def read_observed_points(
    path, *, num_frames: int, num_points: int, max_pairs: int = 200_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame observed points from an ``.npz`` (layouts in docs/data.md).

    Accepted keys (one layout per file):
        ``indptr`` (T' + 1,) and ``indices`` (N,): compressed sparse rows, frame t saw
        ``indices[indptr[t]:indptr[t + 1]]`` (also under the bundle's names
        ``scene_visibility_indptr`` / ``scene_visibility_indices``);
        ``frame_ids`` (N,) and ``point_ids`` (N,): one (frame, point) pair per observation
        (DPVO: a patch's source frame and its point; DROID-SLAM: a keyframe's ``tstamp`` and
        the points its depth map made);
        ``visibility`` (T', P) bool: dense.
        Optional ``frames`` (F,): the video frames the file's observations cover (for a
        keyframe-only export); frames not listed are reported as not covered.

    Args:
        num_frames: T of the bundle; num_points: P of the point cloud the indices refer to.
        max_pairs: refuse files with more observations than this (checked before reading).

    Returns:
        (T, P) bool seen, and (T,) bool covered: the frames the file speaks for.
    """
    check_file(path, "observed points")
    arrays = read_npz(path, what="observed points", max_elements=max_pairs)
    keys = set(arrays)
    T, P = int(num_frames), int(num_points)
    seen = np.zeros((T, P), dtype=bool)
    if {"indptr", "indices"} <= keys or {"scene_visibility_indptr", "scene_visibility_indices"} <= keys:
        indptr = _ints(path, arrays, "indptr" if "indptr" in keys else "scene_visibility_indptr")
        indices = _ints(path, arrays, "indices" if "indices" in keys else "scene_visibility_indices")
        if indptr.size < 1 or indptr[0] != 0 or (np.diff(indptr) < 0).any() or indptr[-1] != indices.size:
            raise InputError(f"{path}: indptr: expected non-decreasing offsets from 0 to len(indices) = {indices.size}")
        frames = np.repeat(np.arange(indptr.size - 1), np.diff(indptr))
        points = indices
    elif {"frame_ids", "point_ids"} <= keys:
        frames, points = _ints(path, arrays, "frame_ids"), _ints(path, arrays, "point_ids")
        if frames.shape != points.shape:
            raise InputError(
                f"{path}: frame_ids, point_ids: expected equal lengths, got {frames.size} and {points.size}"
            )
    elif "visibility" in keys:
        dense = arrays["visibility"]
        if dense.ndim != 2 or dense.shape[1] != P or dense.dtype.kind not in "biu":
            raise InputError(f"{path}: visibility: expected a (T, {P}) bool array, got {dense.dtype} {dense.shape}")
        frames, points = np.nonzero(dense)
    else:
        raise InputError(
            f"{path}: expected keys indptr + indices, frame_ids + point_ids, or visibility; got {sorted(keys)}"
        )
    if points.size and (points.min() < 0 or points.max() >= P):
        raise InputError(f"{path}: point indices: expected values in [0, {P}), got [{points.min()}, {points.max()}]")
    if frames.size and frames.min() < 0:
        raise InputError(f"{path}: frame ids: expected values >= 0, got {frames.min()}")
    inside = frames < T
    seen[frames[inside], points[inside]] = True
    if "frames" in keys:
        listed = _ints(path, arrays, "frames")
        covered = np.zeros(T, dtype=bool)
        covered[listed[(listed >= 0) & (listed < T)]] = True
    else:
        covered = np.ones(T, dtype=bool)
    return seen, covered


def _ints(path, arrays: dict, key: str) -> np.ndarray:
    a = np.asarray(arrays[key])
    if a.ndim != 1 or a.dtype.kind not in "iu":
        raise InputError(f"{path}: {key}: expected a 1-D integer array, got {a.dtype} {a.shape}")
    return a.astype(np.int64)


def estimate_visibility(
    points: np.ndarray,
    cam_to_world: np.ndarray,
    intrinsics: np.ndarray,
    image_size,
    *,
    person_boxes: np.ndarray | None = None,
    person_masks: np.ndarray | None = None,
    joints_cam: np.ndarray | None = None,
    box_margin: float = DEFAULT_BOX_MARGIN,
    region: str = "box",
    limb_radius_m: float = 0.15,
    splat_px: float = 4.0,
    depth_tolerance: float = 0.05,
    max_per_frame: int | None = 2000,
    seed: int = 0,
) -> np.ndarray:
    """(T, P) bool per-frame visibility from a point cloud, with the person hiding what is behind it.

    Args:
        points: (P, 3) scene points in the trajectory's frame; cam_to_world: (T, 4, 4).
        intrinsics: (3, 3) K [px]; image_size: (width, height) [px].
        person_boxes: (T, 4) detector boxes x0, y0, x1, y1 [px]; a frame whose box is empty
            (x1 <= x0 or y1 <= y0) falls back to the joints' box.
        person_masks: (T, H, W) bool person masks (used instead of boxes where a frame's mask is set).
        joints_cam: (T, J, 3) the person's camera-space joints [m] (the SMPL estimate);
            their projected box grown by ``box_margin`` per side is the region where no
            detector region is given. None and no box/mask: no person region (splatting only).
        region: "box" (the detector box, else the joints' box) or "silhouette" (pixels
            within ``limb_radius_m`` of a projected bone of ``joints_cam``: a mask drawn from
            the SMPL estimate, tighter than a box, so fewer points in front of the person's
            box corners are wrongly marked unseen; detector boxes are then not used).
        limb_radius_m: the bones' radius for "silhouette" [m].
        splat_px: splat cell size [px]; a point is hidden when a scene point in its cell is
            nearer by more than ``depth_tolerance`` (relative).
        max_per_frame: keep at most this many random seen points per frame (None: all).
    """
    points = np.asarray(points, dtype=np.float64)
    T, P = cam_to_world.shape[0], points.shape[0]
    W, H = (int(v) for v in image_size)
    if splat_px <= 0 or depth_tolerance < 0 or box_margin < 0:
        raise InputError(
            f"splat_px, depth_tolerance, box_margin: expected > 0, >= 0, >= 0, got {splat_px}, {depth_tolerance}, "
            f"{box_margin}"
        )
    if region not in ("box", "silhouette"):
        raise InputError(f"region: expected 'box' or 'silhouette', got {region!r}")
    if region == "silhouette" and joints_cam is None:
        raise InputError("region: 'silhouette' needs joints_cam (the SMPL estimate's camera-space joints)")
    regions = person_regions(T, intrinsics, person_boxes=person_boxes, joints_cam=joints_cam, box_margin=box_margin)
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(W / splat_px))
    visible = np.zeros((T, P), dtype=bool)
    for t in range(T):
        cam = to_camera(points[None], cam_to_world[t : t + 1])[0]
        uv = project(cam, intrinsics)
        z = cam[:, 2]
        idx = np.nonzero((z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))[0]
        if idx.size == 0:
            continue
        # depth-ordered splatting: the nearest depth per cell hides what lies clearly behind it
        cell = (uv[idx, 1] // splat_px).astype(np.int64) * cols + (uv[idx, 0] // splat_px).astype(np.int64)
        nearest = np.full(int(cell.max()) + 1, np.inf)
        np.minimum.at(nearest, cell, z[idx])
        idx = idx[z[idx] <= nearest[cell] * (1 + depth_tolerance)]
        # the person's region: nothing behind or on the person can be confirmed seen
        u, v = uv[idx, 0], uv[idx, 1]
        if person_masks is not None and person_masks[t].any():
            m = person_masks[t]
            on = m[np.clip(v.astype(np.int64), 0, m.shape[0] - 1), np.clip(u.astype(np.int64), 0, m.shape[1] - 1)]
            idx = idx[~on]
        elif region == "silhouette":
            idx = idx[~on_silhouette(uv[idx], joints_cam[t], intrinsics, limb_radius_m)]
        elif regions is not None:
            x0, y0, x1, y1 = regions[t]
            idx = idx[~((u >= x0) & (u <= x1) & (v >= y0) & (v <= y1))]
        if max_per_frame is not None and len(idx) > max_per_frame:
            idx = rng.choice(idx, max_per_frame, replace=False)
        visible[t, idx] = True
    return visible


def on_silhouette(
    uv: np.ndarray, joints: np.ndarray, intrinsics: np.ndarray, radius_m: float, near: float = 0.05
) -> np.ndarray:
    """(n,) bool: image points within a bone's projected radius of the person (SMPL's tree of bones).

    Args:
        uv: (n, 2) image points [px]; joints: (J, 3) camera-space joints [m]; radius_m: bone radius [m].
    """
    from coin_warp.body import skeleton

    out = np.zeros(len(uv), dtype=bool)
    if len(uv) == 0 or (joints[:, 2] < near).any():
        return out
    ju = project(joints, intrinsics)
    focal = float(intrinsics[0, 0])
    for child, parent in enumerate(skeleton.PARENTS):
        if parent < 0:
            continue
        a, b = ju[parent], ju[child]
        radius_px = focal * radius_m / min(joints[parent, 2], joints[child, 2])
        ab = b - a
        w = np.clip(((uv - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d2 = np.sum((uv - (a + w[:, None] * ab)) ** 2, axis=1)
        out |= d2 <= radius_px**2
    return out


def person_regions(
    num_frames: int,
    intrinsics: np.ndarray,
    *,
    person_boxes: np.ndarray | None,
    joints_cam: np.ndarray | None,
    box_margin: float = DEFAULT_BOX_MARGIN,
    near: float = 0.05,
) -> np.ndarray | None:
    """(T, 4) person regions x0, y0, x1, y1 [px]; None when neither boxes nor joints are given.

    The detector box where non-empty, else the projected joints' box grown as L_HSR grows it;
    empty (x1 < x0) where neither exists.
    """
    if person_boxes is None and joints_cam is None:
        return None
    regions = np.tile(np.array([1.0, 1.0, 0.0, 0.0]), (num_frames, 1))  # empty
    if joints_cam is not None:
        import torch

        from coin_warp.kernels.scene import boxes_from_points, project_joints

        K = np.asarray(intrinsics, dtype=np.float64)
        intr = torch.tensor([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]]], dtype=torch.float64).expand(num_frames, 4)
        uv, valid = project_joints(torch.as_tensor(np.asarray(joints_cam, dtype=np.float64)), intr, near)
        regions = boxes_from_points(uv, valid, box_margin).numpy()
    if person_boxes is not None:
        boxes = np.asarray(person_boxes, dtype=np.float64)
        present = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        regions = np.where(present[:, None], boxes, regions)
    return regions


def visibility_agreement(estimate: np.ndarray, truth: np.ndarray, *, region: np.ndarray | None = None) -> dict:
    """How an estimated (T, P) visibility matches a true one.

    Two fractions: of the truly hidden pairs, those it marks unseen (of those in ``region``, a
    (T, P) bool, when given), and of the pairs it marks seen, those that truly are seen.
    """
    estimate, truth = np.asarray(estimate, bool), np.asarray(truth, bool)
    hidden = ~truth if region is None else (~truth & region)
    return {
        "hidden_marked_unseen": float((~estimate & hidden).sum() / max(1, hidden.sum())),
        "seen_precision": float((estimate & truth).sum() / max(1, estimate.sum())),
        "agreement": float((estimate == truth).mean()),
    }
