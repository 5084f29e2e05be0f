"""The synthetic sequence as a video: the ground-truth person over a checkerboard ground and a sky.

Every frame is drawn by the Warp rasterizer (``coin_warp.kernels.raster``) from the
synthetic camera (the ground truth's cameras and intrinsics): the built-in (or given) body
posed by the ground-truth world motion, coloured by body part, and a ground of 1 m tiles in
two greys, depth-tested together in one mesh; where neither is hit, a sky that brightens
towards the horizon (and a haze below it, past the ground's edge). The light is carried with
the camera. The video's size is the observations' image size, so that the observations
describe this video and a fit's overlay can be drawn on it.

Written as an MPEG-4 Part 2 ``.mp4`` (OpenCV's ``mp4v``, fast and readable by OpenCV,
ffmpeg and common players), to a temporary name renamed at the end.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import torch

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError

VIDEO_FILE = "video.mp4"
DEFAULT_VIDEO_SIZE = (480, 270)  # (width, height) [px]: small, so that --video stays quick
TILE_M = 1.0  # checkerboard tile edge [m]
GROUND_MARGIN_M = 20.0  # ground drawn this far beyond everything the person and cameras visit
FRAMES_PER_LAUNCH = 8

# RGB in [0, 1]
GROUND_COLOURS = ((0.78, 0.78, 0.74), (0.52, 0.53, 0.50))
SKY_ZENITH, SKY_HORIZON, HAZE = (0.42, 0.62, 0.90), (0.86, 0.91, 0.96), (0.70, 0.71, 0.68)
SHIRT, TROUSERS, SHOES, SKIN = (0.20, 0.45, 0.75), (0.25, 0.25, 0.32), (0.12, 0.10, 0.09), (0.88, 0.68, 0.55)
# SMPL joint -> the colour of the vertices it moves most (coin_warp.body.skeleton's order)
_PART_OF_JOINT = (
    TROUSERS, TROUSERS, TROUSERS, SHIRT, TROUSERS, TROUSERS, SHIRT, SHOES, SHOES, SHIRT, SHOES, SHOES,
    SKIN, SHIRT, SHIRT, SKIN, SHIRT, SHIRT, SHIRT, SHIRT, SKIN, SKIN, SKIN, SKIN,
)  # fmt: skip


def body_part_colours(body) -> np.ndarray:
    """(F, 3) RGB per triangle: shirt, trousers, shoes or skin, by the joint that moves its first vertex most."""
    weights = body.lbs_weights.detach().cpu().numpy()  # (V, 24)
    part = np.asarray(_PART_OF_JOINT, dtype=np.float32)[weights.argmax(1)]  # (V, 3)
    return part[body.faces.cpu().numpy()[:, 0]]


def checkerboard_ground(centre_xz: np.ndarray, half_extent: float, tile: float = TILE_M):
    """A square of ``tile``-sized squares on y = 0, alternately coloured.

    Args:
        centre_xz: (2,) world (x, z) the square is centred on [m] (snapped to the tile grid).
        half_extent: half the square's side [m].

    Returns:
        vertices (4 N, 3) [m], faces (2 N, 3), face colours (2 N, 3) for N tiles (each tile
        has its own four corners, so a colour never bleeds into its neighbour).
    """
    n = max(1, int(np.ceil(half_extent / tile)))
    i0, k0 = np.floor(np.asarray(centre_xz) / tile).astype(int)
    ii, kk = np.meshgrid(np.arange(i0 - n, i0 + n), np.arange(k0 - n, k0 + n), indexing="ij")
    ii, kk = ii.ravel(), kk.ravel()
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    xz = (np.stack([ii, kk], 1)[:, None] + corners[None]) * tile  # (N, 4, 2)
    vertices = np.stack([xz[..., 0], np.zeros(xz.shape[:2]), xz[..., 1]], -1).reshape(-1, 3)
    base = 4 * np.arange(len(ii))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    colour = np.asarray(GROUND_COLOURS)[(ii + kk) % 2]
    return vertices, faces, np.repeat(colour, 2, axis=0)


def sky(cam_to_world: np.ndarray, intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
    """(B, H, W, 3) background RGB for (B, 4, 4) camera-to-world transforms.

    By each pixel ray's world elevation: zenith blue fading to a pale horizon, haze below it.
    """
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    pixels = np.stack([xs + 0.5, ys + 0.5, np.ones((height, width), np.float32)], -1)
    rays = pixels @ np.linalg.inv(intrinsics).T.astype(np.float32)  # (H, W, 3) camera frame
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    # a ray's world height component is the world up axis (row 1 of R) dotted with it
    up = np.einsum("hwj,bj->bhw", rays, cam_to_world[:, 1, :3].astype(np.float32))  # sine of the elevation
    above = np.sqrt(np.clip(up, 0.0, 1.0))[..., None]
    colour = (1 - above) * np.asarray(SKY_HORIZON, np.float32) + above * np.asarray(SKY_ZENITH, np.float32)
    return np.where(up[..., None] >= 0, colour, np.asarray(HAZE, np.float32))


def render_video(
    path: str | os.PathLike,
    truth,
    body,
    image_size,
    *,
    fps: float | None = None,
    device: str = "cpu",
) -> str:
    """Draw the ground truth's person and world from its cameras into an mp4 at ``path``.

    Args:
        path: the ``.mp4`` to write.
        truth: the sequence's ``GroundTruth`` (world SMPL motion, cameras, intrinsics; T frames).
        body: the BodyModel the sequence was made with.
        image_size: (width, height) [px]: the observations' image size, which the
            intrinsics belong to.
        fps: frame rate (default: the ground truth's).
        device: where the body is posed and the rasterizer runs.

    Returns:
        ``path`` as a string.
    """
    from coin_warp.kernels.raster import rasterize, to_uint8

    width, height = (int(v) for v in image_size)
    if width < 16 or height < 16:
        raise InputError(f"video size: expected at least 16 x 16 pixels, got {width} x {height}")
    fps = float(truth.fps if fps is None else fps)
    T = truth.transl.shape[0]
    cams = np.asarray(truth.cam_to_world, dtype=np.float64)
    visited = np.concatenate([truth.joints[:, 0, [0, 2]], cams[:, [0, 2], 3]])
    centre = 0.5 * (visited.min(0) + visited.max(0))
    half = 0.5 * float((visited.max(0) - visited.min(0)).max()) + GROUND_MARGIN_M
    ground_v, ground_f, ground_c = checkerboard_ground(centre, half)
    body_f = body.faces.cpu().numpy()
    faces = np.concatenate([body_f, ground_f + body.v_template.shape[0]])
    colours = np.concatenate([body_part_colours(body), ground_c]).astype(np.float32)
    world_to_cam = np.linalg.inv(cams)
    body = body.to(device)
    betas = torch.as_tensor(np.asarray(truth.betas, dtype=np.float32), device=device)[None, : body.num_betas]

    def as_t(a):
        return torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)

    ground_t = as_t(ground_v)
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise InputError(f"video: OpenCV cannot write an mp4 to {path}")
        try:
            for start in range(0, T, FRAMES_PER_LAUNCH):
                frames = slice(start, min(T, start + FRAMES_PER_LAUNCH))
                n = frames.stop - frames.start
                with torch.no_grad():
                    posed = body(
                        betas.expand(n, -1), as_t(truth.global_orient[frames]),
                        as_t(truth.body_pose[frames]).reshape(n, -1), as_t(truth.transl[frames]),
                    ).vertices  # fmt: skip
                vertices = torch.cat([posed, ground_t.expand(n, -1, -1)], 1)
                images = rasterize(
                    vertices, faces, as_t(world_to_cam[frames, :3, :3]), as_t(world_to_cam[frames, :3, 3]),
                    truth.intrinsics, (width, height), face_colors=colours,
                    background=as_t(sky(cams[frames], truth.intrinsics, width, height)),
                )  # fmt: skip
                for frame in to_uint8(images.color):
                    writer.write(np.ascontiguousarray(frame[..., ::-1]))  # OpenCV writes BGR
        finally:
            writer.release()
    return os.fspath(path)
