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

Everything that can be wrong is checked before the first frame is drawn: the result and the
observations must have the same frame count, the body SMPL's vertex count (the fit's
parameters pose SMPL's mesh), the video must open and have the observations' frame count and
image size, and the output folder must be writable. Each gives an InputError naming it. The
video is written to a temporary name and renamed at the end, so a failure (or a video that
turns out shorter than it said) leaves no partial file, nor an output folder made for it.

A relative ``video_path`` is read relative to the observations file's folder (where
``coin-warp synth --video`` puts it), else relative to the working folder.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from coin_warp.atomic import atomic_path
from coin_warp.body import skeleton
from coin_warp.validate import InputError

OVERLAY_FILE = "overlay.mp4"
SMPL_NUM_VERTICES = 6890  # the mesh topology a fit's SMPL parameters pose
KEYPOINT_MIN_CONF = 0.3
MESH_COLOUR = (0.55, 0.75, 0.95)  # RGB in [0, 1]: a light blue, apart from most videos' colours
MESH_OPACITY = 0.75
FRAMES_PER_LAUNCH = 8
MAX_WORLD_POINTS = 4000  # scene points drawn in the world view


@dataclass
class OverlayInputs:
    """Checked inputs of an overlay (T frames of W x H pixels).

    Attributes:
        result: the ``FitResult``.
        observations: its ``Observations`` (intrinsics, keypoints, scene points, fps).
        video_path: the video file, resolved.
        body: the BodyModel the motion is posed with.
        out_dir: where ``overlay.mp4`` goes.
    """

    result: object
    observations: object
    video_path: Path
    body: object
    out_dir: Path

    @property
    def num_frames(self) -> int:
        return int(self.observations.num_frames)

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.observations.image_size[0]), int(self.observations.image_size[1])


def prepare_overlay(result_path, observations_path, out_dir, *, body_path=None) -> OverlayInputs:
    """Load and check everything an overlay needs (see the module doc); nothing is written.

    Raises:
        FileNotFoundError: the result, observations or body file does not exist.
        InputError: an input does not fit the others, the video is missing or unreadable,
            or the output folder cannot be written (the message names which).
    """
    from coin_warp.body import load_body_model
    from coin_warp.data.observations import Observations
    from coin_warp.fit.fitter import FitResult

    if not os.path.isfile(result_path):
        raise FileNotFoundError(f"fit result not found: {result_path}")
    try:
        result = FitResult.load(result_path)
    except (KeyError, TypeError, ValueError, OSError, EOFError) as error:
        raise InputError(f"{result_path}: not a coin-warp fit result ({type(error).__name__}: {error})") from None
    if observations_path is None:
        raise InputError("--overlay: needs --observations OBS.npz (the intrinsics, keypoints and video of the fit)")
    obs = Observations.load(observations_path)
    T = int(np.shape(result.transl)[0])
    if T != obs.num_frames:
        raise InputError(f"--observations: {observations_path} has {obs.num_frames} frames, the fit result {result_path} has {T}")
    for name in ("joints", "cam_to_world"):
        if not np.isfinite(getattr(result, name)).all():
            raise InputError(f"{result_path}: {name} holds non-finite values; nothing to draw")
    if body_path is not None and not os.path.exists(body_path):
        raise FileNotFoundError(f"--body: SMPL model file not found: {body_path}")
    body = load_body_model(body_path)
    V = int(body.v_template.shape[0])
    if V != SMPL_NUM_VERTICES:
        raise InputError(
            f"--body: {body_path or 'the body'} has {V} vertices, the fit result's SMPL parameters pose SMPL's "
            f"{SMPL_NUM_VERTICES}-vertex mesh"
        )
    video = resolve_video_path(obs.video_path, observations_path)
    check_video(video, obs.num_frames, (int(obs.image_size[0]), int(obs.image_size[1])))
    check_out_dir(out_dir)
    return OverlayInputs(result=result, observations=obs, video_path=video, body=body, out_dir=Path(out_dir))


def resolve_video_path(video_path: str | None, observations_path) -> Path:
    """The observations' ``video_path``: absolute as it is; relative, from the observations'
    folder when the file is there, else from the working folder."""
    if not video_path:
        raise InputError(f"--observations: {observations_path} names no video_path; an overlay needs the video it came from")
    path = Path(video_path)
    if not path.is_absolute():
        beside = Path(observations_path).resolve().parent / path
        path = beside if beside.exists() or not path.exists() else path
    if not path.is_file():
        raise InputError(f"video_path: {video_path} (of {observations_path}) is not a file (looked at {path})")
    return path


def check_video(path: Path, num_frames: int, image_size: tuple[int, int]) -> None:
    """Raise InputError unless OpenCV reads ``path`` as ``num_frames`` frames of ``image_size``."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"video_path: OpenCV cannot read {path} as a video")
        ok, frame = capture.read()
        if not ok or frame is None:
            raise InputError(f"video_path: {path} holds no readable frame")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()
    size = (frame.shape[1], frame.shape[0])
    if size != tuple(image_size):
        raise InputError(f"video_path: {path} has frames of {size[0]} x {size[1]} px, the observations' image_size is "
                         f"{image_size[0]} x {image_size[1]}")  # fmt: skip
    if count != num_frames:
        raise InputError(f"video_path: {path} has {count} frames, the observations have {num_frames}")


def check_out_dir(out_dir) -> None:
    """Raise InputError unless ``out_dir`` is (or can be made as) a folder we can write into."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a folder")
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"--out: {existing} is a file, so the folder {out} cannot be made")
    try:  # a real file says for sure (os.access misjudges root and some mounts)
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise InputError(f"--out: cannot write into {existing} ({error.strerror or error})") from None


def write_overlay(inputs: OverlayInputs, *, device: str | None = None) -> Path:
    """Draw every frame (see the module doc) into ``inputs.out_dir / overlay.mp4``; returns its path."""
    from coin_warp.warp_runtime import cuda_available

    device = device or ("cuda" if cuda_available() else "cpu")
    out = inputs.out_dir
    made = [p for p in (out, *out.parents) if not p.exists()]
    out.mkdir(parents=True, exist_ok=True)
    path = out / OVERLAY_FILE
    try:
        with atomic_path(path) as tmp:
            _draw_video(inputs, tmp, device)
    except BaseException:
        for folder in made:  # the folders made for it, innermost first, if still empty
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    return path


def _draw_video(inputs: OverlayInputs, path: Path, device: str) -> None:
    from coin_warp.kernels.raster import rasterize, to_uint8

    obs, result = inputs.observations, inputs.result
    W, H = inputs.image_size
    T = inputs.num_frames
    world = WorldView(result, obs, (W, H))
    body = inputs.body.to(device)
    faces = body.faces.cpu().numpy()
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)
    betas = as_t(result.betas)[None, : body.num_betas]
    world_to_cam = np.linalg.inv(np.asarray(result.cam_to_world, dtype=np.float64))
    capture = cv2.VideoCapture(str(inputs.video_path))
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
                    raise InputError(f"video_path: {inputs.video_path} ended after {t} frames, the observations have {T}")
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
                cv2.putText(view, f"frame {t}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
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
    for p, ok in zip(points, good):
        if ok:
            cv2.circle(image, _pixel(p), 2, (40, 40, 230), -1, cv2.LINE_AA)


def _pixel(p) -> tuple[int, int]:
    x, y = _pixels(np.asarray(p, dtype=np.float64)[None])[0].tolist()
    return x, y


def _pixels(points: np.ndarray) -> np.ndarray:
    """(N, 2) float pixels -> (N, 2) int, rounded and kept in the range OpenCV's drawing takes."""
    return np.round(np.clip(np.nan_to_num(points), -1e5, 1e5)).astype(np.int64)


class WorldView:
    """The world from a fixed virtual camera above and behind everything the person and the
    cameras visit; the grid and scene points drawn once, the moving parts per frame."""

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
        for p, q in zip(_pixels(ua[keep]).tolist(), _pixels(ub[keep]).tolist()):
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
        corners = np.array([[0, 0, 1], [W, 0, 1], [W, H, 1], [0, H, 1]], dtype=np.float64) @ np.linalg.inv(self.obs.intrinsics).T
        c2w = np.asarray(self.result.cam_to_world[t], dtype=np.float64)
        world = (depth * corners) @ c2w[:3, :3].T + c2w[:3, 3]
        centre = np.repeat(c2w[None, :3, 3], 4, 0)
        return np.concatenate([centre, world]), np.concatenate([world, np.roll(world, -1, 0)])

    def draw(self, t: int) -> np.ndarray:
        """The world view of frame ``t`` (BGR, H x W)."""
        image = self.background.copy()
        if t > 0:
            self._lines(image, self.centres[:t], self.centres[1 : t + 1], (200, 160, 110))  # the cameras' path
            self._lines(image, self.pelvis[:t] * [1, 0, 1], self.pelvis[1 : t + 1] * [1, 0, 1], (90, 90, 220), 2)  # trail
        for past in range(0, t, max(1, self.obs.num_frames // 8)):
            self._lines(image, *self.frustum(past), (210, 180, 140))
        self._lines(image, *self.frustum(t), (170, 90, 20), 2)
        joints = np.asarray(self.result.joints[t], dtype=np.float64)
        children = [j for j, p in enumerate(skeleton.PARENTS) if p >= 0]
        self._lines(image, joints[skeleton.PARENTS[children]], joints[children], (40, 40, 40), 2)
        return image


def render_overlay(result_path, observations_path, out_dir, *, body_path=None, device: str | None = None) -> Path:
    """``prepare_overlay`` then ``write_overlay``: the checked inputs drawn into ``out_dir/overlay.mp4``."""
    return write_overlay(prepare_overlay(result_path, observations_path, out_dir, body_path=body_path), device=device)
