"""Metrics of a fit against ground truth (synthetic data): W-MPJPE, WA-MPJPE, camera ATE, scale error.

- W-MPJPE: world joints after the rigid alignment of the first frame's joints (the world's
  heading and origin are a free gauge of the fit), mean over frames and joints [m].
- WA-MPJPE: after one similarity (Umeyama) alignment of the whole sequence's joints [m].
- ATE: camera centres after a similarity alignment of the trajectories [m].
- scale error: |s - s_true| / s_true.
"""
from __future__ import annotations

import numpy as np

from coin_warp.validate import InputError


def umeyama(source: np.ndarray, target: np.ndarray, *, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """(c, R, t) minimising sum |c R x + t - y|^2 over (N, 3) point pairs (Umeyama 1991)."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3 or len(source) < 3:
        raise InputError(f"source, target: expected two (N, 3) arrays with N >= 3, got {source.shape} and {target.shape}")
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    U, D, Vt = np.linalg.svd(xt.T @ xs / len(source))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0  # a rotation, not a reflection
    R = U @ S @ Vt
    var = (xs**2).sum() / len(source)
    c = float(np.trace(np.diag(D) @ S) / var) if with_scale and var > 0 else 1.0
    return c, R, mu_t - c * R @ mu_s


def _apply(c, R, t, x):
    return c * x @ R.T + t


def w_mpjpe(joints: np.ndarray, truth: np.ndarray) -> float:
    """(T, J, 3) estimate vs truth, rigidly aligned on the first frame's joints [m]."""
    c, R, t = umeyama(joints[0], truth[0], with_scale=False)
    return float(np.linalg.norm(_apply(c, R, t, joints) - truth, axis=-1).mean())


def wa_mpjpe(joints: np.ndarray, truth: np.ndarray) -> float:
    """(T, J, 3) estimate vs truth after a similarity alignment of all frames [m]."""
    c, R, t = umeyama(joints.reshape(-1, 3), truth.reshape(-1, 3))
    return float(np.linalg.norm(_apply(c, R, t, joints) - truth, axis=-1).mean())


def camera_ate(cam_to_world: np.ndarray, truth: np.ndarray) -> float:
    """RMSE of (T, 4, 4) camera centres after a similarity alignment [m]."""
    est, gt = cam_to_world[:, :3, 3], truth[:, :3, 3]
    c, R, t = umeyama(est, gt)
    return float(np.sqrt((np.linalg.norm(_apply(c, R, t, est) - gt, axis=-1) ** 2).mean()))


def fit_metrics(joints, cam_to_world, scale, truth) -> dict:
    """All four metrics of an estimate against a GroundTruth."""
    return {
        "w_mpjpe_m": w_mpjpe(joints, truth.joints), "wa_mpjpe_m": wa_mpjpe(joints, truth.joints),
        "camera_ate_m": camera_ate(cam_to_world, truth.cam_to_world),
        "scale_error": abs(float(scale) - truth.slam_scale) / truth.slam_scale,
    }  # fmt: skip
