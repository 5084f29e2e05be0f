"""Exporting a fit for other tools and for a person to look at (``coin-warp export``).

From a ``result.npz`` (``FitResult``) into one folder:

- ``smpl_world.npz``: the world motion as SMPL parameters, in the fit's world frame (Y up,
  metres): ``global_orient`` (T, 3), ``body_pose`` (T, 23, 3), ``transl`` (T, 3), ``betas``
  (10,), the AMASS-style ``poses`` (T, 72) and ``trans`` (T, 3) of the same, ``contacts``
  (T, 4), the world ``joints`` (T, 24, 3) and ``fps``;
- ``cameras_world.tum``: the world camera trajectory in TUM format (timestamp tx ty tz qx qy
  qz qw, camera-to-world, timestamps frame / fps), readable by SLAM evaluation tools and by
  ``coin-warp import``;
- ``meshes/frame_NNNNN.obj`` every ``mesh_every``-th frame (trimesh), on the built-in body or
  the SMPL file given;
- ``motion.mp4`` and ``motion.png``: a side view of the skeleton following the person and a
  top view of the root's trail with the cameras (dots) and their viewing directions.

Every file is written to a temporary name and renamed (``coin_warp.atomic``), so an
interrupted export leaves no half-written file behind.
"""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError

SMPL_FILE = "smpl_world.npz"
TUM_FILE = "cameras_world.tum"
MESH_DIR = "meshes"
VIDEO_FILE = "motion.mp4"
PICTURE_FILE = "motion.png"


def export_result(
    result_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    fps: float = 30.0,
    mesh_every: int = 0,
    body_path: str | os.PathLike | None = None,
    video: bool = True,
) -> list[Path]:
    """Write the files listed in the module doc; returns their paths."""
    from coin_warp.fit.fitter import FitResult

    if not os.path.isfile(result_path):
        raise FileNotFoundError(f"fit result not found: {result_path}")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a positive frame rate, got {fps}")
    if mesh_every < 0:
        raise InputError(f"mesh_every: expected 0 (no meshes) or a positive frame step, got {mesh_every}")
    try:
        result = FitResult.load(result_path)
    except (KeyError, TypeError, ValueError, OSError) as error:
        raise InputError(f"{result_path}: not a coin-warp fit result ({type(error).__name__}: {error})") from None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_smpl(result, out / SMPL_FILE, fps), write_cameras(result, out / TUM_FILE, fps)]
    if mesh_every:
        written += write_meshes(result, out / MESH_DIR, mesh_every, body_path)
    if video:
        written += write_views(result, out, fps)
    return written


def write_smpl(result, path: Path, fps: float) -> Path:
    T = result.transl.shape[0]
    arrays = dict(
        global_orient=result.global_orient, body_pose=result.body_pose.reshape(T, 23, 3), transl=result.transl,
        betas=result.betas, poses=np.concatenate([result.global_orient, result.body_pose.reshape(T, 69)], 1),
        trans=result.transl, contacts=result.contacts, joints=result.joints, fps=np.float64(fps),
        scale=np.float64(result.scale), up_axis=np.array("y"),
    )  # fmt: skip
    with atomic_path(path) as tmp:
        np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def write_cameras(result, path: Path, fps: float) -> Path:
    from coin_warp.data.adapters.trajectory import write_tum

    with atomic_path(path) as tmp:
        # float64: quaternions of rotations near 180 degrees lose ~1e-4 in float32
        write_tum(tmp, np.arange(result.cam_to_world.shape[0]) / fps, result.cam_to_world.astype(np.float64))
    return path


def write_meshes(result, folder: Path, every: int, body_path=None) -> list[Path]:
    """OBJ meshes of every ``every``-th frame (posed in the world frame)."""
    import torch
    import trimesh

    from coin_warp.body import load_body_model

    body = load_body_model(body_path)
    frames = np.arange(0, result.transl.shape[0], every)
    as_t = lambda a: torch.as_tensor(np.asarray(a)[frames], dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        out = body(
            torch.as_tensor(result.betas, dtype=torch.float32)[None, : body.num_betas], as_t(result.global_orient),
            as_t(result.body_pose).reshape(len(frames), 23, 3), as_t(result.transl),
        )  # fmt: skip
    faces = body.faces.cpu().numpy()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for t, vertices in zip(frames, out.vertices.cpu().numpy()):
        path = folder / f"frame_{t:05d}.obj"
        with atomic_path(path) as tmp:
            trimesh.Trimesh(vertices, faces, process=False).export(tmp)
        written.append(path)
    return written


# ---------------------------------------------------------------------- pictures
def _top_view(points: np.ndarray, centre: np.ndarray, scale: float, size: int) -> np.ndarray:
    """(..., 3) world points [m] -> (..., 2) pixels of the view from above (x right, z down)."""
    return np.stack([(points[..., 0] - centre[0]) * scale + size / 2, (points[..., 2] - centre[1]) * scale + size / 2], -1)


def _frame(result, t: int, size: int, centre: np.ndarray, top_scale: float) -> np.ndarray:
    from coin_warp.prior.render import draw_skeleton, side_view

    joints, cams = result.joints, result.cam_to_world
    side = np.full((size, size, 3), 255, np.uint8)
    ground = int(size * 0.9)
    cv2.line(side, (0, ground), (size, ground), (190, 190, 190), 1)
    draw_skeleton(side, side_view(joints[t], size, float(joints[t, 0, 2]), size / 2.4), result.contacts[t])
    cv2.putText(side, f"frame {t}", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    top = np.full((size, size, 3), 245, np.uint8)
    trail = _top_view(joints[: t + 1, 0], centre, top_scale, size)
    cv2.polylines(top, [trail.astype(np.int32)], False, (150, 150, 150), 1, cv2.LINE_AA)
    cam_trail = _top_view(cams[: t + 1, :3, 3], centre, top_scale, size)
    cv2.polylines(top, [cam_trail.astype(np.int32)], False, (200, 170, 120), 1, cv2.LINE_AA)
    here = _top_view(cams[t, :3, 3], centre, top_scale, size)
    ahead = _top_view(cams[t, :3, 3] + 0.5 * cams[t, :3, 2], centre, top_scale, size)  # the optical axis
    cv2.arrowedLine(top, tuple(int(v) for v in here), tuple(int(v) for v in ahead), (200, 120, 40), 2, cv2.LINE_AA, tipLength=0.3)
    draw_skeleton(top, _top_view(joints[t], centre, top_scale, size))
    cv2.putText(top, "top view: person, camera", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([side, top], 1)


def _layout(result, size: int) -> tuple[np.ndarray, float]:
    """The top view's centre (x, z) and scale [px/m]: the person's and the cameras' extent."""
    xz = np.concatenate([result.joints[:, 0, [0, 2]], result.cam_to_world[:, [0, 2], 3]])
    low, high = xz.min(0), xz.max(0)
    extent = max(2.0, float((high - low).max()) * 1.15)
    return (low + high) / 2, size / extent


def write_views(result, out: Path, fps: float, *, size: int = 360, picture_frames: int = 6) -> list[Path]:
    """motion.mp4 (every frame) and motion.png (``picture_frames`` frames, one row each)."""
    if not np.isfinite(result.joints).all() or not np.isfinite(result.cam_to_world).all():
        raise InputError("fit result: joints or cameras are not finite; nothing to draw")
    centre, scale = _layout(result, size)
    T = result.joints.shape[0]
    with atomic_path(out / VIDEO_FILE) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * size, size))
        for t in range(T):
            writer.write(_frame(result, t, size, centre, scale))
        writer.release()
    picks = np.linspace(0, T - 1, min(picture_frames, T)).round().astype(int)
    picture = np.concatenate([_frame(result, int(t), size, centre, scale) for t in picks], 0)
    with atomic_path(out / PICTURE_FILE) as tmp:
        cv2.imwrite(str(tmp), picture)
    return [out / VIDEO_FILE, out / PICTURE_FILE]
