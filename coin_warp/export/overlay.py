"""The fit drawn over its video (``coin-warp export RESULT --overlay --observations OBS.npz``).

Every frame of the video the observations name (``video_path``) is read with OpenCV, and
the fitted body (the world SMPL motion of ``result.npz`` on the built-in or given body) is
drawn over it by the Warp rasterizer (``coin_warp.kernels.raster``) from the fitted camera
of that frame (``cam_to_world``) with the observations' intrinsics: shaded, depth-tested,
blended over the picture so the person beneath shows through. The observed 2D keypoints
(those with confidence >= 0.3) and their limbs are drawn on top.

Beside it goes a world view from a fixed virtual camera above and behind the scene: a 1 m
ground grid, the scene points (SLAM points mapped to the world by the fit's gauge,
X_world = R0 (s X_slam) + h0 up), the person's trail (pelvis so far) and skeleton, the
cameras' path and frustums (the current one bold). The two panels side by side, each of the
video's size, make ``overlay.mp4`` (OpenCV's ``mp4v``) at the observations' frame rate.

An output of ``coin_warp.export.export_result`` (``OUTPUTS["overlay"]``): its inputs are
read and checked there (coin_warp.export.inputs: the result's and the observations' frame
counts, the body's SMPL vertex count, the output folder), and ``check_overlay`` adds what
an overlay needs before anything is written: the observations, and a readable video of their
frame count and image size. The file is written into the export's staging folder, so a
failure mid-way (a video shorter than its container said) leaves nothing behind.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from coin_warp.body import skeleton
from coin_warp.validate import InputError

OVERLAY_FILE = "overlay.mp4"
KEYPOINT_MIN_CONF = 0.3
MESH_COLOUR = (0.55, 0.75, 0.95)  # RGB in [0, 1]: a light blue, apart from most videos' colours
MESH_OPACITY = 0.75
FRAMES_PER_LAUNCH = 8
MAX_WORLD_POINTS = 4000  # scene points drawn in the world view


def check_overlay(inputs) -> None:
    """Raise InputError unless ``inputs`` (``ExportInputs``) can make an overlay.

    It needs observations naming a video that OpenCV reads with their frame count and image size.
    """
    from coin_warp.export.inputs import check_video, video_file

    if inputs.observations is None:
        raise InputError("--overlay: needs --observations OBS.npz (the intrinsics, keypoints and video of the fit)")
    if video_file(inputs) is None:
        raise InputError(f"--overlay: the observations {inputs.observations_path} name no video_path; an overlay needs "
                         "the video they came from")  # fmt: skip
    check_video(inputs)


def write_overlay(inputs, folder: Path, *, device: str | None = None) -> list[Path]:
    """Draw every frame (see the module doc) into ``folder / overlay.mp4``; returns [its path]."""
    from coin_warp.export.inputs import video_file
    from coin_warp.warp_runtime import cuda_available

    device = device or ("cuda" if cuda_available() else "cpu")
    path = Path(folder) / OVERLAY_FILE
    _draw_video(inputs, video_file(inputs), path, device)
    return [path]


def render_overlay(result_path, observations_path, out_dir, *, body_path=None) -> Path:
    """Export a fit with its overlay; returns the overlay's path.

    The SMPL parameters and cameras, which every export writes, go beside it.
    """
    from coin_warp.export import export_result

    written = export_result(result_path, out_dir, body_path=body_path, observations_path=observations_path, video=False,
                            overlay=True)  # fmt: skip
    return next(p for p in written if p.name == OVERLAY_FILE)


def _draw_video(inputs, video_path: Path, path: Path, device: str) -> None:
    from coin_warp.kernels.raster import rasterize, to_uint8

    obs, result = inputs.observations, inputs.result
    W, H = (int(v) for v in obs.image_size)
    T = inputs.num_frames
    world = WorldView(result, obs, (W, H))
    body = inputs.body_model.to(device)
    faces = body.faces.cpu().numpy()

    def as_t(a):
        return torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)

    betas = as_t(result.betas)[None, : body.num_betas]
    world_to_cam = np.linalg.inv(np.asarray(result.cam_to_world, dtype=np.float64))
    capture = cv2.VideoCapture(str(video_path))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(obs.fps), (2 * W, H))
    if not writer.isOpened():
        capture.release()
        raise InputError(f"--out: OpenCV cannot write an mp4 to {path}")
    try:
        for start in range(0, T, FRAMES_PER_LAUNCH):
            frames = range(start, min(T, start + FRAMES_PER_LAUNCH))
            pictures = []
            for t in frames:
                ok, picture = capture.read()
                if not ok:  # the container's count promised more
                    raise InputError(f"video_path: {video_path} ended after {t} frames, the observations have {T}")
                pictures.append(picture[..., ::-1])  # BGR -> RGB
            pictures = np.stack(pictures).astype(np.float32)
            sel = slice(frames.start, frames.stop)
            with torch.no_grad():
                vertices = body(
                    betas.expand(len(frames), -1), as_t(result.global_orient[sel]),
                    as_t(result.body_pose[sel]).reshape(len(frames), -1), as_t(result.transl[sel]),
                ).vertices  # fmt: skip
            drawn = rasterize(
                vertices, faces, as_t(world_to_cam[sel, :3, :3]), as_t(world_to_cam[sel, :3, 3]), obs.intrinsics,
                (W, H), face_colors=MESH_COLOUR,
            )  # fmt: skip
            covered = (drawn.face >= 0).cpu().numpy()
            mesh = to_uint8(drawn.color)[covered].astype(np.float32)
            blended = pictures
            blended[covered] = MESH_OPACITY * mesh + (1 - MESH_OPACITY) * pictures[covered]
            for i, t in enumerate(frames):
                view = np.ascontiguousarray(blended[i][..., ::-1]).astype(np.uint8)  # back to BGR
                draw_keypoints(view, obs, t)
                cv2.putText(
                    view, f"frame {t}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
                )
                writer.write(np.concatenate([view, world.draw(t)], 1))
    finally:
        writer.release()
        capture.release()


def draw_keypoints(image: np.ndarray, obs, t: int) -> None:
    """The observed 2D keypoints of frame ``t`` (confidence >= KEYPOINT_MIN_CONF) and their limbs, in place (BGR)."""
    from coin_warp.body import keypoints as kp

    points, conf = obs.keypoints_2d[t], obs.keypoints_2d_conf[t]
    good = conf >= KEYPOINT_MIN_CONF
    for a, b in kp.edges(obs.keypoints_2d_format):
        if good[a] and good[b]:
            cv2.line(image, _pixel(points[a]), _pixel(points[b]), (60, 220, 60), 1, cv2.LINE_AA)
    for p, ok in zip(points, good, strict=True):
        if ok:
            cv2.circle(image, _pixel(p), 2, (40, 40, 230), -1, cv2.LINE_AA)


def _pixel(p) -> tuple[int, int]:
    x, y = _pixels(np.asarray(p, dtype=np.float64)[None])[0].tolist()
    return x, y


def _pixels(points: np.ndarray) -> np.ndarray:
    """(N, 2) float pixels -> (N, 2) int, rounded and kept in the range OpenCV's drawing takes."""
    return np.round(np.clip(np.nan_to_num(points), -1e5, 1e5)).astype(np.int64)


class WorldView:
    """The world from a fixed virtual camera above and behind the scene.

    It sees everything the person and the cameras visit; the grid and the scene points are
    drawn once, the moving parts per frame.
    """

    def __init__(self, result, obs, image_size: tuple[int, int], *, fov_deg: float = 55.0) -> None:
        from coin_warp.data.synth.cameras import intrinsics_from_fov, look_at

        self.width, self.height = image_size
        self.result, self.obs = result, obs
        self.pelvis = np.asarray(result.joints[:, 0], dtype=np.float64)
        self.centres = np.asarray(result.cam_to_world[:, :3, 3], dtype=np.float64)
        xz = np.concatenate([self.pelvis[:, [0, 2]], self.centres[:, [0, 2]]])
        low, high = xz.min(0), xz.max(0)
        middle = np.array([(low[0] + high[0]) / 2, 0.0, (low[1] + high[1]) / 2])
        extent = max(3.0, float((high - low).max()))
        # from behind the cameras' mean viewing direction, so the person is seen as they were filmed
        forward = np.asarray(result.cam_to_world[:, :3, 2], dtype=np.float64).mean(0) * [1.0, 0.0, 1.0]
        forward = forward / np.linalg.norm(forward) if np.linalg.norm(forward) > 1e-6 else np.array([0.0, 0.0, 1.0])
        eye = middle - 1.3 * extent * forward + [0.0, 1.1 * extent, 0.0]
        R_c2w = look_at(eye[None], middle[None])[0]
        self.R, self.t = R_c2w.T, -R_c2w.T @ eye
        self.K = intrinsics_from_fov((self.width, self.height), fov_deg)
        self.background = self._static(middle, extent)

    def project(self, points: np.ndarray):
        """(N, 3) world -> (N, 2) pixels and (N,) in-front flags of the virtual camera."""
        cam = np.asarray(points, dtype=np.float64) @ self.R.T + self.t
        z = cam[:, 2]
        uv = cam[:, :2] / np.where(z > 1e-6, z, 1e-6)[:, None] @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, z > 0.1

    def _lines(self, image, a: np.ndarray, b: np.ndarray, colour, thickness: int = 1) -> None:
        ua, ka = self.project(a)
        ub, kb = self.project(b)
        keep = ka & kb
        for p, q in zip(_pixels(ua[keep]).tolist(), _pixels(ub[keep]).tolist(), strict=True):
            cv2.line(image, p, q, colour, thickness, cv2.LINE_AA)

    def _static(self, middle: np.ndarray, extent: float) -> np.ndarray:
        image = np.full((self.height, self.width, 3), 250, np.uint8)
        half = int(np.ceil(extent * 0.75)) + 2
        ticks = np.arange(-half, half + 1, dtype=np.float64)
        x0, z0 = np.round(middle[0]), np.round(middle[2])
        starts = np.concatenate([np.stack([x0 + ticks, 0 * ticks, np.full_like(ticks, z0 - half)], 1),
                                 np.stack([np.full_like(ticks, x0 - half), 0 * ticks, z0 + ticks], 1)])  # fmt: skip
        ends = np.concatenate([np.stack([x0 + ticks, 0 * ticks, np.full_like(ticks, z0 + half)], 1),
                               np.stack([np.full_like(ticks, x0 + half), 0 * ticks, z0 + ticks], 1)])  # fmt: skip
        self._lines(image, starts, ends, (215, 215, 215))
        obs, r = self.obs, self.result
        if obs.has_scene and len(obs.scene_points):
            pick = np.random.default_rng(0).permutation(len(obs.scene_points))[:MAX_WORLD_POINTS]
            world = float(r.scale) * obs.scene_points[pick].astype(np.float64) @ np.asarray(r.R0, np.float64).T
            world[:, 1] += float(r.h0)
            uv, ok = self.project(world)
            inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
            px = uv[inside].astype(int)
            image[px[:, 1], px[:, 0]] = (150, 150, 150)
        cv2.putText(image, "world: grid 1 m, scene points, trail, cameras", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (60, 60, 60), 1, cv2.LINE_AA)  # fmt: skip
        return image

    def frustum(self, t: int, depth: float = 0.35) -> tuple[np.ndarray, np.ndarray]:
        """Line segments (a, b), each (8, 3) world [m], of camera t's frustum to ``depth`` metres."""
        W, H = self.width, self.height
        corners = (
            np.array([[0, 0, 1], [W, 0, 1], [W, H, 1], [0, H, 1]], dtype=np.float64)
            @ np.linalg.inv(self.obs.intrinsics).T
        )
        c2w = np.asarray(self.result.cam_to_world[t], dtype=np.float64)
        world = (depth * corners) @ c2w[:3, :3].T + c2w[:3, 3]
        centre = np.repeat(c2w[None, :3, 3], 4, 0)
        return np.concatenate([centre, world]), np.concatenate([world, np.roll(world, -1, 0)])

    def draw(self, t: int) -> np.ndarray:
        """The world view of frame ``t`` (BGR, H x W)."""
        image = self.background.copy()
        if t > 0:
            self._lines(image, self.centres[:t], self.centres[1 : t + 1], (200, 160, 110))  # the cameras' path
            self._lines(
                image, self.pelvis[:t] * [1, 0, 1], self.pelvis[1 : t + 1] * [1, 0, 1], (90, 90, 220), 2
            )  # trail
        for past in range(0, t, max(1, self.obs.num_frames // 8)):
            self._lines(image, *self.frustum(past), (210, 180, 140))
        self._lines(image, *self.frustum(t), (170, 90, 20), 2)
        joints = np.asarray(self.result.joints[t], dtype=np.float64)
        children = [j for j, p in enumerate(skeleton.PARENTS) if p >= 0]
        self._lines(image, joints[skeleton.PARENTS[children]], joints[children], (40, 40, 40), 2)
        return image
