"""Synthetic camera trajectories that film a moving person, and the pinhole camera maths they use.

Cameras are OpenCV (x right, y down, z forward), stored camera-to-world as (T, 4, 4) in the
world frame (Y-up). Kinds:

* ``static``: a fixed camera seeing the whole path;
* ``panning``: fixed position, turning to follow the person;
* ``orbiting``: circling the person while looking at them;
* ``tracking``: following the person at a fixed world offset (a dolly);
* ``handheld``: following or panning with hand shake (centimetre sway, degree-level rotation jitter);
* ``fast``: HCM-like moves: quick orbits that change direction, changes of distance and height,
  whip pans that throw the person off-centre, strong shake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coin_warp.data.synth import curves
from coin_warp.geometry.rigid import rigid
from coin_warp.validate import InputError

CAMERA_KINDS = ("static", "panning", "orbiting", "tracking", "handheld", "fast")
UP = np.array([0.0, 1.0, 0.0])


@dataclass
class CameraTrack:
    """A filmed sequence's cameras.

    cam_to_world: (T, 4, 4) rigid transforms [m]; intrinsics: (3, 3) K [px];
    image_size: (2,) int (width, height) [px]; kind: one of CAMERA_KINDS.
    """

    cam_to_world: np.ndarray
    intrinsics: np.ndarray
    image_size: np.ndarray
    kind: str


# ---------------------------------------------------------------------------- camera maths
def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = UP) -> np.ndarray:
    """(T, 3, 3) camera-to-world rotations of OpenCV cameras at ``eye`` looking at ``target`` (T, 3)."""
    z = target - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, up)
    x = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-9)
    y = np.cross(z, x)  # image down = world down for a level camera
    return np.stack([x, y, z], axis=-1)


def to_camera(points_world: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """(T, N, 3) world points -> (T, N, 3) camera coordinates for (T, 4, 4) camera-to-world transforms."""
    R, c = cam_to_world[:, :3, :3], cam_to_world[:, :3, 3]
    return np.einsum("tji,tnj->tni", R, points_world - c[:, None])


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera points -> (..., 2) pixels, u = K x / z (points behind the camera give garbage: mask by z)."""
    z = np.where(np.abs(points_cam[..., 2:]) < 1e-9, 1e-9, points_cam[..., 2:])
    uv = points_cam[..., :2] / z
    return uv @ K[:2, :2].T + K[:2, 2]


def intrinsics_from_fov(image_size, fov_x_deg: float) -> np.ndarray:
    """(3, 3) K of a centred pinhole with horizontal field of view ``fov_x_deg`` and square pixels."""
    w, h = image_size
    f = 0.5 * w / np.tan(0.5 * np.deg2rad(fov_x_deg))
    return np.array([[f, 0.0, 0.5 * w], [0.0, f, 0.5 * h], [0.0, 0.0, 1.0]])


def axis_angle_matrices(r: np.ndarray) -> np.ndarray:
    """(T, 3) axis-angle -> (T, 3, 3) by Rodrigues (numpy, for small perturbations and drifts)."""
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = r / np.maximum(theta, 1e-12)
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    zero = np.zeros_like(x)
    Kx = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(-1, 3, 3)
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


# ---------------------------------------------------------------------------- trajectories
def _smooth(x: np.ndarray, fps: float, seconds: float) -> np.ndarray:
    """(T, C) exponential smoothing forwards then backwards (zero lag), time constant ``seconds``."""
    a = 1.0 - np.exp(-1.0 / (fps * seconds))
    y = x.copy()
    for t in range(1, len(y)):
        y[t] = y[t - 1] + a * (x[t] - y[t - 1])
    for t in range(len(y) - 2, -1, -1):
        y[t] = y[t + 1] + a * (y[t] - y[t + 1])
    return y


def _shake(rng, T, fps, position_m: float, rotation_deg: float, period: float):
    """(T, 3) position sway [m] and (T, 3, 3) rotation jitter, smooth at ``period`` seconds plus a faster tremor."""
    pos = np.stack([curves.slow_noise(rng, T, fps, period) for _ in range(3)], 1) * position_m
    rot = np.stack(
        [curves.slow_noise(rng, T, fps, period) + 0.4 * curves.slow_noise(rng, T, fps, period / 4) for _ in range(3)], 1
    )
    return pos, axis_angle_matrices(np.deg2rad(rotation_deg) * rot / 1.08)


def make_camera(
    kind: str,
    pelvis: np.ndarray,
    rng: np.random.Generator,
    *,
    fps: float = 30.0,
    image_size=(1280, 720),
    fov_deg: tuple[float, float] = (50.0, 75.0),
) -> CameraTrack:
    """A camera trajectory of ``kind`` filming a person whose pelvis follows ``pelvis`` (T, 3) [m].

    Args:
        kind: one of CAMERA_KINDS.
        pelvis: (T, 3) world pelvis positions of the filmed person [m].
        rng: the only source of randomness.
        fps: frame rate [1/s] (sets how fast shakes and moves are).
        image_size: (width, height) [px].
        fov_deg: range the horizontal field of view is drawn from [deg].
    """
    if kind not in CAMERA_KINDS:
        raise InputError(f"camera kind: expected one of {CAMERA_KINDS}, got {kind!r}")
    T = pelvis.shape[0]
    fov = rng.uniform(*fov_deg)
    K = intrinsics_from_fov(image_size, fov)
    # aim at the smoothed chest: the camera operator does not follow the gait's sway
    target = _smooth(pelvis + [0.0, 0.25, 0.0], fps, 0.5)
    centre = 0.5 * (pelvis.min(0) + pelvis.max(0))
    extent = np.linalg.norm(pelvis.max(0)[[0, 2]] - pelvis.min(0)[[0, 2]])
    azimuth = rng.uniform(-np.pi, np.pi)
    height = rng.uniform(0.9, 2.2)
    # far enough that the person (about 2 m tall with margin) fills at most ~60 % of the image height
    near = 2.2 / (2 * np.tan(0.5 * np.deg2rad(fov) * image_size[1] / image_size[0])) / 0.6
    ring = lambda a, r: np.stack([r * np.sin(a), np.zeros_like(a), r * np.cos(a)], -1)  # noqa: E731
    t = np.arange(T) / fps
    extra = np.eye(3)[None].repeat(T, 0)  # rotation applied in the camera frame after aiming
    if kind in ("static", "panning"):
        distance = max(near, 0.6 * extent + rng.uniform(2.5, 5.0))
        eye = np.tile(centre + ring(np.array(azimuth), distance) + [0, height - centre[1], 0], (T, 1))
        look = np.tile(centre + [0, 0.25, 0], (T, 1)) if kind == "static" else target
    elif kind == "orbiting":
        rate = rng.choice([-1, 1]) * rng.uniform(0.15, 0.6)  # [rad/s]
        distance = max(near, rng.uniform(3.0, 6.0))
        eye = target + ring(azimuth + rate * t, distance) + [0, height - 1.2, 0]
        look = target
    elif kind in ("tracking", "handheld"):
        distance = max(near, rng.uniform(2.5, 5.5))
        follow = kind == "tracking" or rng.random() < 0.5
        if follow:
            eye = _smooth(target, fps, 1.0) + ring(np.array(azimuth), distance) + [0, height - 1.2, 0]
        else:  # handheld panning from a standing operator
            distance = max(near, 0.6 * extent + rng.uniform(2.5, 5.0))
            eye = np.tile(centre + ring(np.array(azimuth), distance) + [0, height - centre[1], 0], (T, 1))
        look = target
        if kind == "handheld":
            sway, extra = _shake(rng, T, fps, rng.uniform(0.01, 0.04), rng.uniform(0.5, 1.5), rng.uniform(0.4, 1.0))
            eye = eye + sway
    else:  # fast
        rate = rng.uniform(0.6, 2.0) * curves.slow_noise(rng, T, fps, rng.uniform(1.0, 2.5))  # reversing orbits
        angle = azimuth + np.concatenate([[0.0], np.cumsum(rate[1:]) / fps])
        distance = np.maximum(near, rng.uniform(2.5, 4.5) + 1.2 * curves.slow_noise(rng, T, fps, 2.0))
        lift = height - 1.2 + 0.5 * curves.slow_noise(rng, T, fps, 2.0)
        eye = target + ring(angle, distance) + np.stack([np.zeros(T), lift, np.zeros(T)], 1)
        # whip pans: the aim swings off the person and back, quickly
        offset = np.stack([curves.slow_noise(rng, T, fps, 0.8) for _ in range(3)], 1) * [0.5, 0.2, 0.5]
        look = target + offset
        sway, extra = _shake(rng, T, fps, rng.uniform(0.03, 0.07), rng.uniform(1.5, 3.5), rng.uniform(0.25, 0.6))
        eye = eye + sway
    eye[:, 1] = np.maximum(eye[:, 1], 0.3)  # never below the floor
    R = look_at(eye, look) @ extra
    return CameraTrack(cam_to_world=rigid(R, eye), intrinsics=K, image_size=np.array(image_size), kind=kind)
