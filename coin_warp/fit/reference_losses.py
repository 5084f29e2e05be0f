"""Plain-torch references of the loss kernels: the same math, written the obvious way.

The tests check every Warp kernel against these (value and gradient) and the benchmark
times them as the baseline. They take the same arguments as the kernels' public functions
(after the kernels' own input checks, so they check nothing themselves).
"""
from __future__ import annotations

import torch

from coin_warp.body.skeleton import CONTACT_JOINTS


def reprojection_loss(points_world, R_w2c, t_w2c, K, keypoints2d, conf, *, sigma=100.0, conf_threshold=0.3, near=0.05):
    """L2D: (1/N) sum w rho(|pi(R X + t) - x|^2), Geman-McClure rho, near-plane culling."""
    cam = torch.einsum("...ij,...kj->...ki", R_w2c, points_world) + t_w2c.unsqueeze(-2)
    z = cam[..., 2]
    z_safe = z.clamp(min=near)
    if K.dim() == 2:
        f = torch.stack([K[0, 0], K[1, 1]])
        c = torch.stack([K[0, 2], K[1, 2]])
    else:
        f = torch.stack([K[..., 0, 0], K[..., 1, 1]], dim=-1).unsqueeze(-2)
        c = torch.stack([K[..., 0, 2], K[..., 1, 2]], dim=-1).unsqueeze(-2)
    uv = f * cam[..., :2] / z_safe.unsqueeze(-1) + c
    e = ((uv - keypoints2d) ** 2).sum(-1)
    rho = sigma**2 * e / (sigma**2 + e)
    keep = (conf >= conf_threshold) & (conf > 0) & (z >= near)
    w = torch.where(keep, conf, torch.zeros_like(conf))
    frames = points_world[..., 0, 0].numel()
    return (w * rho).sum() / frames


def joints3d_loss(joints, target, conf, *, rotation=None, root=0):
    """L3D: (1/N) sum_j w_j |A (X_j - X_root) - (Y_j - Y_root)|^2."""
    local = joints - joints[..., root : root + 1, :]
    if rotation is not None:
        local = torch.einsum("...ij,...kj->...ki", rotation, local)
    diff = local - (target - target[..., root : root + 1, :])
    frames = joints[..., 0, 0].numel()
    return (conf * (diff**2).sum(-1)).sum() / frames


def contact_loss(joints, contact, *, contact_joints=CONTACT_JOINTS):
    """Lcontact: (1/(B (T-1))) sum c_t c_{t+1} |X_{t+1} - X_t|^2 over the contact joints."""
    if joints.dim() == 3:
        joints, contact = joints.unsqueeze(0), contact.unsqueeze(0)
    feet = joints[:, :, list(contact_joints), :]
    step = feet[:, 1:] - feet[:, :-1]
    w = contact[:, 1:] * contact[:, :-1]
    return (w * (step**2).sum(-1)).sum() / (joints.shape[0] * (joints.shape[1] - 1))


def smoothness_loss(x):
    """Lsmooth: (1/(B (T-2))) sum_t |x_{t+1} - 2 x_t + x_{t-1}|^2 over (B, T, ...) features."""
    if x.dim() == 2:
        x = x.unsqueeze(0)
    x = x.reshape(x.shape[0], x.shape[1], -1)
    acc = x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
    return (acc**2).sum() / (x.shape[0] * (x.shape[1] - 2))
