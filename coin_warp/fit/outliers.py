"""Frames where the 3D joint detector failed, found from the detections alone.

A 3D detector (HybrIK, NLF) sometimes fails grossly on a single frame: the pose mirrored,
the body turned about, a limb thrown across. L3D is a squared error, so one such frame pulls
its pose far toward the failure, and at the ends of a sequence, where Lsmooth has fewest
terms to hold it, the fit follows it almost all the way (measured on a synthetic walk whose
frame 0 was a failure: that frame's PA-MPJPE went from 35 mm at the init to 113 mm after the
fit, where the detection itself was 209 mm off). A failure is a jump away from every
neighbour and back, so each frame's root-relative joints are compared with its neighbours'
(``neighbour_difference``; the first and last frames are tested too); a frame far from
them, in metres and against the sequence's own typical difference, is dropped from
L3D. Not in the paper; docs/losses.md.
"""

from __future__ import annotations

import numpy as np

from coin_warp.validate import InputError

# [m] a frame's neighbour_difference above this is a failure: synthetic HybrIK failures (the
# pose thrown off by 25 degrees a joint, the body turned about) were 0.3-0.5 m from their
# neighbours' median, ordinary frames 0.03-0.05 m at the 98th percentile (every motion kind).
DEFAULT_THRESHOLD = 0.1
# ... and at least this many times the sequence's median difference (fast motions differ more)
RATIO = 4.0


def neighbour_difference(joints_3d: np.ndarray, valid: np.ndarray, radius: int = 3) -> np.ndarray:
    """(T,) each frame's mean joint distance [m] from the median of its valid neighbours' joints.

    ``joints_3d`` (T, J, 3) detections (root-relative ones are formed here); ``valid`` (T,) bool;
    neighbours are the frames within ``radius`` of it, itself excluded, so that a failed frame
    never votes for itself and a frame beside a failure outvotes it with its other neighbours
    (near an end they are all on one side: three of them keep that vote). NaN where a frame is
    invalid or has fewer than two valid neighbours.
    """
    joints = np.asarray(joints_3d, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise InputError(f"joints_3d: expected (T, J, 3), got shape {joints.shape}")
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != joints.shape[:1]:
        raise InputError(f"valid: expected ({joints.shape[0]},) like joints_3d's frames, got shape {valid.shape}")
    if radius < 1:
        raise InputError(f"radius: expected at least 1 frame, got {radius}")
    local = joints - joints[:, :1]
    local[~valid] = np.nan
    T = len(local)
    neighbours = np.full((2 * radius, *local.shape), np.nan)
    for row, gap in enumerate([g for g in range(-radius, radius + 1) if g != 0]):
        lo, hi = max(0, -gap), min(T, T - gap)  # frames n with n + gap inside the sequence
        neighbours[row, lo:hi] = local[lo + gap : hi + gap]
    count = np.isfinite(neighbours[..., 0, 0]).sum(0)
    difference = np.full(T, np.nan)
    enough = (count >= 2) & valid
    median = np.nanmedian(neighbours[:, enough], axis=0)
    difference[enough] = np.linalg.norm(local[enough] - median, axis=-1).mean(-1)
    return difference


def joints3d_outliers(
    joints_3d: np.ndarray, valid: np.ndarray, threshold: float = DEFAULT_THRESHOLD, radius: int = 3
) -> np.ndarray:
    """(T,) bool: the frames whose 3D detection is a gross failure (see the module's text).

    A frame is one when its ``neighbour_difference`` exceeds both ``threshold`` [m] and
    RATIO x the sequence's median difference. ``threshold`` 0 finds none.
    """
    if threshold < 0:
        raise InputError(f"threshold: expected >= 0 metres (0: keep every frame), got {threshold}")
    difference = neighbour_difference(joints_3d, valid, radius)
    if threshold == 0 or not np.isfinite(difference).any():
        return np.zeros(len(difference), dtype=bool)
    limit = max(threshold, RATIO * float(np.nanmedian(difference)))
    return np.nan_to_num(difference, nan=0.0) > limit


__all__ = ["DEFAULT_THRESHOLD", "joints3d_outliers", "neighbour_difference"]
