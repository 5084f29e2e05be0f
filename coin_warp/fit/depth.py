"""The person's depth from the 2D keypoints: the camera-space estimate moved along its viewing ray.

A monocular 3D estimator (HybrIK) places the body at a depth it infers from the body's apparent
size; its error grows with the distance (tens of percent at 15-30 m) and varies slowly, as a
wrong focal length or a wrong body size make it. Moving the body along the ray through its
pelvis changes neither its pose nor where it appears, only its size in the image, so the 2D
keypoints pin that one number per frame: the factor k on the pelvis position that makes the
estimated body, moved to k P, project onto the detected keypoints best (confidence-weighted
squared pixel error). L2D pulls the same way during the fit, but by Adam steps of the
translation's learning rate (a few metres over a stage), which leave most of a 20 %
error at 20 m in place; the lift starts from the 2D-consistent depth instead. Not in the
paper (docs/fit.md, "The person's depth from the keypoints").

What it cannot see: a body estimated too tall or too short is placed consistently too far or
too near, and the keypoints agree with it; that error stays.
"""

from __future__ import annotations

import numpy as np

MIN_CONFIDENCE = 0.3  # the paper's mask threshold: keypoints below it do not count
MIN_KEYPOINTS = 6  # fewer confident keypoints in a frame: its depth is left as estimated
# The search covers depths from 1 / MAX_FACTOR to MAX_FACTOR times the estimate. Far away the
# simulated detector's depth errs by tens of percent (a mean of 41-70 % on own runs that reach
# 37-51 m), so whole runs of frames needed more than 3x, the bound until 2026-12-24, and the
# running median kept their raw depth (docs/fit.md, "The search's bounds").
MAX_FACTOR = 10.0
_GRID = 121  # log-spaced factors in the first search (3.9 % apart), then golden-section refinement
SMOOTH_FRAMES = 15  # the corrected depth's running median (0.5 s at 30 fps): 2D noise and bad frames drop out


def _residuals(k, pelvis, offsets, uv, weight, K) -> np.ndarray:
    """(T, G) confidence-weighted squared pixel error of the body moved to k * pelvis, for (T, G) factors k."""
    points = k[..., None, None] * pelvis[:, None, None, :] + offsets[:, None]  # (T, G, J, 3)
    z = np.maximum(points[..., 2], 1e-3)
    u = K[0, 0] * points[..., 0] / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    err = (u - uv[:, None, :, 0]) ** 2 + (v - uv[:, None, :, 1]) ** 2
    return (err * weight[:, None]).sum(-1)


def depth_factors(keypoints_cam, pelvis_cam, keypoints_2d, confidences, intrinsics, valid) -> np.ndarray:
    """(T,) factors k: the body moved to k times its pelvis position fits the 2D keypoints best.

    Args:
        keypoints_cam: (T, K, 3) the estimated body's keypoints in the camera frame [m], in the
            2D keypoints' format; pelvis_cam: (T, 3) its pelvis [m].
        keypoints_2d: (T, K, 2) [px]; confidences: (T, K); intrinsics: (3, 3); valid: (T,) bool.

    Frames that are invalid, have fewer than ``MIN_KEYPOINTS`` confident keypoints, or whose
    best factor lies at the search's bounds are left unsolved: NaN (``smoothed_factors`` fills
    them from the solved frames around them).
    """
    keypoints_cam = np.asarray(keypoints_cam, dtype=np.float64)
    pelvis = np.asarray(pelvis_cam, dtype=np.float64)
    uv = np.asarray(keypoints_2d, dtype=np.float64)
    conf = np.asarray(confidences, dtype=np.float64)
    K = np.asarray(intrinsics, dtype=np.float64)
    T = len(pelvis)
    weight = np.where(conf >= MIN_CONFIDENCE, conf, 0.0)
    usable = np.asarray(valid, dtype=bool) & ((weight > 0).sum(1) >= MIN_KEYPOINTS) & (pelvis[:, 2] > 0.1)
    offsets = keypoints_cam - pelvis[:, None]
    factors = np.full(T, np.nan)
    if not usable.any():
        return factors
    idx = np.flatnonzero(usable)
    grid = np.exp(np.linspace(-np.log(MAX_FACTOR), np.log(MAX_FACTOR), _GRID))
    step = grid[1] / grid[0]
    best = np.empty(len(idx))
    for chunk in np.array_split(np.arange(len(idx)), max(1, len(idx) // 512)):
        f = idx[chunk]
        args = (pelvis[f], offsets[f], uv[f], weight[f], K)
        cost = _residuals(np.broadcast_to(grid, (len(f), _GRID)), *args)
        i = cost.argmin(1)
        # refine in log k around the grid's best by golden-section search over one grid step each side
        lo, hi = np.log(grid[i] / step), np.log(grid[i] * step)
        for _ in range(32):
            a, b = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            ca = _residuals(np.exp(a)[:, None], *args)[:, 0]
            cb = _residuals(np.exp(b)[:, None], *args)[:, 0]
            hi, lo = np.where(ca < cb, b, hi), np.where(ca < cb, lo, a)
        k = np.exp(0.5 * (lo + hi))
        at_bound = (i == 0) | (i == _GRID - 1)
        best[chunk] = np.where(at_bound, np.nan, k)
    factors[idx] = best
    return factors


def smoothed_factors(pelvis_cam, factors, valid) -> np.ndarray:
    """(T,) factors after a running median of the corrected depth over ``SMOOTH_FRAMES`` valid frames.

    The median runs over k * depth (the corrected depth, which varies slowly), not over k: a
    frame whose estimate jumped keeps its own correction. Unsolved frames (NaN factors) take
    the corrected depth interpolated in log depth between the solved valid frames around
    them (held at the ends) before the median: the estimate's own depth is what the keypoints
    could not confirm, and at its bounds what they ruled out. Without any solved frame every
    factor is 1 (the estimate kept).
    """
    pelvis = np.asarray(pelvis_cam, dtype=np.float64)
    depth = pelvis[:, 2]
    factors = np.asarray(factors, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    solved = valid & np.isfinite(factors) & (depth > 0)
    out = np.ones(len(depth))
    if not solved.any():
        return out
    frames = np.flatnonzero(solved)
    corrected = np.exp(np.interp(np.arange(len(depth)), frames, np.log(factors[frames] * depth[frames])))
    idx = np.flatnonzero(valid)
    half = SMOOTH_FRAMES // 2
    for n, t in enumerate(idx):
        window = idx[max(0, n - half): n + half + 1]
        out[t] = np.median(corrected[window]) / depth[t] if depth[t] > 0 else 1.0
    return out


__all__ = ["depth_factors", "smoothed_factors"]
