"""Today's files for scripts and tools: SMPL parameters, TUM cameras, OBJ meshes, a video.

Each writer takes the checked ``ExportInputs`` (coin_warp.export.inputs) and a folder, and
returns the paths it wrote:

- ``smpl_world.npz`` (``write_smpl``): the world motion as SMPL parameters, in the fit's
  world frame (Y up, metres): ``global_orient`` (T, 3), ``body_pose`` (T, 23, 3), ``transl``
  (T, 3), ``betas`` (10,), the AMASS-style ``poses`` (T, 72) and ``trans`` (T, 3) of the
  same, ``contacts`` (T, 4), the world ``joints`` (T, 24, 3) and ``fps``;
- ``cameras_world.tum`` (``write_cameras``): the world camera trajectory in TUM format
  (timestamp tx ty tz qx qy qz qw, camera-to-world, timestamps frame / fps), readable by SLAM
  evaluation tools and by ``coin-warp import``;
- ``meshes/frame_NNNNN.obj`` (``write_meshes``) every ``every``-th frame (trimesh), on the
  built-in body or the SMPL file given;
- ``motion.mp4`` and ``motion.png`` (``write_views``): a side view of the skeleton following
  the person and a top view of the root's trail with the cameras (dots) and their viewing
  directions.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from coin_warp.validate import InputError

SMPL_FILE = "smpl_world.npz"
TUM_FILE = "cameras_world.tum"
MESH_DIR = "meshes"
VIDEO_FILE = "motion.mp4"
PICTURE_FILE = "motion.png"


def write_smpl(inputs, folder: Path) -> list[Path]:
    """smpl_world.npz: the world motion as SMPL parameters (module doc)."""
    result, fps, path = inputs.result, inputs.fps, folder / SMPL_FILE
    T = result.transl.shape[0]
    arrays = dict(
        global_orient=result.global_orient, body_pose=result.body_pose.reshape(T, 23, 3), transl=result.transl,
        betas=result.betas, poses=np.concatenate([result.global_orient, result.body_pose.reshape(T, 69)], 1),
        trans=result.transl, contacts=result.contacts, joints=result.joints, fps=np.float64(fps),
        scale=np.float64(result.scale), up_axis=np.array("y"),
    )  # fmt: skip
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()})
    return [path]


def write_cameras(inputs, folder: Path) -> list[Path]:
    """cameras_world.tum: the world cameras, camera-to-world, timestamps frame / fps."""
    from coin_warp.data.adapters.trajectory import write_tum

    cams, path = inputs.result.cam_to_world, folder / TUM_FILE
    # float64: quaternions of rotations near 180 degrees lose ~1e-4 in float32
    write_tum(path, np.arange(cams.shape[0]) / inputs.fps, cams.astype(np.float64))
    return [path]


def write_meshes(inputs, folder: Path, every: int) -> list[Path]:
    """meshes/frame_NNNNN.obj of every ``every``-th frame (posed in the world frame)."""
    import trimesh

    if every < 1:
        raise InputError(f"mesh_every: expected a positive frame step, got {every}")
    frames = np.arange(0, inputs.num_frames, every)
    vertices = inputs.pose(frames).vertices.numpy()
    faces = inputs.body_model.faces.cpu().numpy()
    (folder / MESH_DIR).mkdir(parents=True, exist_ok=True)
    written = []
    for t, verts in zip(frames, vertices, strict=False):
        path = folder / MESH_DIR / f"frame_{t:05d}.obj"
        trimesh.Trimesh(verts, faces, process=False).export(path)
        written.append(path)
    return written


# ---------------------------------------------------------------------- pictures
def _top_view(points: np.ndarray, centre: np.ndarray, scale: float, size: int) -> np.ndarray:
    """(..., 3) world points [m] -> (..., 2) pixels of the view from above (x right, z down)."""
    return np.stack(
        [(points[..., 0] - centre[0]) * scale + size / 2, (points[..., 2] - centre[1]) * scale + size / 2], -1
    )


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
    cv2.arrowedLine(
        top, tuple(int(v) for v in here), tuple(int(v) for v in ahead), (200, 120, 40), 2, cv2.LINE_AA, tipLength=0.3
    )
    draw_skeleton(top, _top_view(joints[t], centre, top_scale, size))
    cv2.putText(top, "top view: person, camera", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([side, top], 1)


def _layout(result, size: int) -> tuple[np.ndarray, float]:
    """The top view's centre (x, z) and scale [px/m]: the person's and the cameras' extent."""
    xz = np.concatenate([result.joints[:, 0, [0, 2]], result.cam_to_world[:, [0, 2], 3]])
    low, high = xz.min(0), xz.max(0)
    extent = max(2.0, float((high - low).max()) * 1.15)
    return (low + high) / 2, size / extent


def write_views(inputs, out: Path, *, size: int = 360, picture_frames: int = 6) -> list[Path]:
    """motion.mp4 (every frame) and motion.png (``picture_frames`` frames, one row each)."""
    result, fps = inputs.result, inputs.fps
    centre, scale = _layout(result, size)
    T = result.joints.shape[0]
    writer = cv2.VideoWriter(str(out / VIDEO_FILE), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * size, size))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write an mp4 video to {out / VIDEO_FILE}")
    for t in range(T):
        writer.write(_frame(result, t, size, centre, scale))
    writer.release()
    picks = np.linspace(0, T - 1, min(picture_frames, T)).round().astype(int)
    picture = np.concatenate([_frame(result, int(t), size, centre, scale) for t in picks], 0)
    if not cv2.imwrite(str(out / PICTURE_FILE), picture):
        raise OSError(f"OpenCV cannot write {out / PICTURE_FILE}")
    return [out / VIDEO_FILE, out / PICTURE_FILE]
