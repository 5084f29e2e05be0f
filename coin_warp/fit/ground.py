"""The ground in the SLAM scene: gravity, and the scale from the feet that stand on it.

SLAM reconstructs the floor the person walks on (in SLAM units, at the unknown scale s). The
camera-space body estimate is metric. Where a foot stands on the floor, the camera's height
above the floor is known twice: in metres from the body (the camera-to-sole vector along the
floor's normal) and in SLAM units from the scene (the camera centre's distance to the plane).
Their ratio is s, frame by frame. This is not in the paper (its s starts from SLAM and is
pushed by L_HSR, a one-sided bound); docs/fit.md says why we start from it:

- It is two-sided. L_HSR's bound (``variables.scene_scale``) needs scene points just behind
  the person; on a long walk the body hides mostly far walls, and the bound errs low (a
  quarter low on 300-frame runs with a static camera).
- Its error from the body's depth error is small: the body is misplaced along the viewing
  ray, so the camera-to-sole height errs only by the camera's height above or below the
  person's centre times the relative depth error.

The plane also gives gravity: its normal is a better up axis than the body's mean up axis
(people lean, jump, crouch; measured 11 degrees off on a 300-frame jump).

The ratio is taken over the first seconds of the video only (``ground_scale``'s ``frames``).
SLAM's rotation drifts from its first frame on, and a camera tilted by an angle a against the
floor's normal misjudges its height above the sole by about the person's distance times a: on
24 own 60-second sequences under moving cameras, the first 10 seconds gave a median |scale
error| of 4.0 % (worst 21 %) against 6.2 % (worst 51 %) from every frame, and on a 10,000-frame
walk 1.5 % against 31 % (docs/fit.md). The first 3 seconds did better still on 40 held-out
15-second sequences (median 2.3 % against 4.2 %, over 5 % on 6 of 34 moving cameras against 14).

The plane is found by RANSAC among planes within ``MAX_TILT_DEG`` of the body's up axis that
have every camera on one side, with an inlier band proportional to the cameras' height above
the plane (SLAM units carry no scale), then refined by least squares on its inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_TILT_DEG = 30.0  # the plane's normal to the body's up axis: more is a wall or a slope
INLIER_BAND = 0.02  # inlier distance, as a fraction of the cameras' median height above the plane
MIN_INLIERS = 50  # fewer floor points: no floor
MIN_FRACTION = 0.05  # of the scene's points
MIN_CAMERA_HEIGHT = 0.2  # [m] below this, the camera's height is too small a lever for s
MIN_RATIO_FRAMES = 3  # fewer usable frames: no scale from the floor
GROUND_SECONDS = 3.0  # the scale from the video's first seconds, before SLAM's tilt drifts (the default)
_HYPOTHESES = 512
_REFINE = 3


@dataclass
class GroundPlane:
    """The floor in SLAM axes: n . x = offset, n a unit normal pointing to the cameras' side."""

    normal: np.ndarray  # (3,)
    offset: float  # [SLAM units]
    inliers: int
    fraction: float  # of the scene's points

    def heights(self, x: np.ndarray) -> np.ndarray:
        """Signed heights above the plane of points ``x`` (..., 3) [SLAM units]."""
        return x @ self.normal - self.offset


def fit_ground_plane(points: np.ndarray, camera_centres: np.ndarray, up_hint: np.ndarray, *, seed: int = 0):
    """The floor under the cameras, or None when the scene has none.

    Args:
        points: (P, 3) scene points [SLAM units].
        camera_centres: (T, 3) SLAM camera centres [SLAM units].
        up_hint: (3,) unit vector, the body's mean up axis in SLAM axes (only bounds the tilt).
        seed: the hypotheses' draws (the result is deterministic given it).
    """
    points = np.asarray(points, dtype=np.float64)
    centres = np.asarray(camera_centres, dtype=np.float64)
    up = np.asarray(up_hint, dtype=np.float64)
    up = up / max(np.linalg.norm(up), 1e-12)
    if len(points) < max(3, MIN_INLIERS) or len(centres) == 0:
        return None
    rng = np.random.default_rng(seed)
    triples = points[rng.integers(0, len(points), size=(_HYPOTHESES, 3))]  # (H, 3, 3)
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12
    normals = normals[keep] / length[keep, None]
    normals *= np.sign(normals @ up)[:, None]  # up the body's way
    offsets = np.einsum("hi,hi->h", normals, triples[keep, 0])
    tilted = normals @ up < np.cos(np.deg2rad(MAX_TILT_DEG))
    above = centres @ normals.T - offsets  # (T, H) each camera's height above each plane
    height = np.median(above, axis=0)
    below = (above > 0).mean(0) >= 0.9  # a floor is under (nearly) every camera
    ok = ~tilted & below & (height > 0)
    if not ok.any():
        return None
    normals, offsets, height = normals[ok], offsets[ok], height[ok]
    band = INLIER_BAND * height
    # score in chunks: (H, P) distances would be large for big clouds
    score = np.zeros(len(normals), dtype=np.int64)
    for lo in range(0, len(points), 8192):
        chunk = points[lo : lo + 8192]
        score += (np.abs(chunk @ normals.T - offsets) < band).sum(0)
    best = int(score.argmax())
    normal, offset, width = normals[best], float(offsets[best]), float(band[best])
    inliers = np.abs(points @ normal - offset) < width
    for _ in range(_REFINE):  # least squares on the inliers, band kept relative to the camera height
        if inliers.sum() < 3:
            return None
        mean = points[inliers].mean(0)
        _, _, vt = np.linalg.svd(points[inliers] - mean, full_matrices=False)
        normal = vt[2] * np.sign(vt[2] @ up)
        offset = float(normal @ mean)
        width = INLIER_BAND * float(np.median(centres @ normal - offset))
        if width <= 0:
            return None
        inliers = np.abs(points @ normal - offset) < width
    count = int(inliers.sum())
    if count < MIN_INLIERS or count < MIN_FRACTION * len(points):
        return None
    return GroundPlane(normal=normal, offset=offset, inliers=count, fraction=count / len(points))


def ground_scale(
    plane: GroundPlane,
    joints_cam: np.ndarray,
    R_slam: np.ndarray,
    c_slam: np.ndarray,
    valid: np.ndarray,
    contact_joints,
    clearance: np.ndarray,
    frames: int | None = None,
) -> float | None:
    """The scale from the camera's height above the floor: in metres from the body, in SLAM units from the scene.

    Per frame, the body's height of the camera above its lowest sole (each contact joint's
    height along the floor's normal, less its standing height above the sole) over the SLAM
    camera centre's height above the plane; the median over frames. In a frame where both
    feet are off the floor (a jump's flight) the ratio is high; the median outvotes those
    frames as long as they are fewer than half. (Down-weighting far frames, whose height
    errs by the SLAM camera's tilt drift times the distance, measured no better.)

    Args:
        joints_cam: (T, J, 3) camera-space joints [m]; R_slam (T, 3, 3), c_slam (T, 3): SLAM
            camera-to-world; valid: (T,) bool; clearance: (len(contact_joints),) [m].
        frames: use only the first ``frames`` frames (None: all); where they give no usable
            ratio, all frames are used.

    Returns:
        s [m per SLAM unit], or None when no frame gives a usable ratio.
    """
    joints = np.asarray(joints_cam, dtype=np.float64)[:, list(contact_joints)]
    normal_cam = np.einsum("tij,i->tj", np.asarray(R_slam, dtype=np.float64), plane.normal)  # R^T n
    metres = (np.asarray(clearance)[None] - np.einsum("tkj,tj->tk", joints, normal_cam)).max(1)  # camera above sole
    slam_units = plane.heights(np.asarray(c_slam, dtype=np.float64))
    ok = np.asarray(valid, dtype=bool) & (metres > MIN_CAMERA_HEIGHT) & (slam_units > 0)
    if frames is not None and ok[:frames].sum() >= MIN_RATIO_FRAMES:
        ok = ok & (np.arange(len(ok)) < frames)
    if ok.sum() < MIN_RATIO_FRAMES:
        return None
    return float(np.median(metres[ok] / slam_units[ok]))


__all__ = ["GroundPlane", "fit_ground_plane", "ground_scale"]
