"""The denoised init's root put back where the cameras see the person (not in the paper).

The controlled denoiser's sample (``init.denoise``) keeps the lifted motion's pose and mends
its jitter, but its root path is the prior's: each window is canonicalised at its first frame,
so the sample inherits that frame's position error (HybrIK's depth error there) and then
integrates its own velocity, which drifts from the person's as the window goes on. Measured on
our own 150-frame sequences (docs/fit.md, "The denoised init's root"): the lifted root's
camera-space error is 12-38 mm across the image and tens of centimetres in depth, varying
frame to frame; the denoised root's is 0.1-0.3 m across (1.2 m at the 90th percentile under an
orbiting camera) and 0.1-0.7 m in depth, a steady offset plus a drift. The Adam stages then
meet 2D keypoints 20-45 px away (median) and bend the body to reach them faster than the root
translation can move (0.01 m a step).

The anchor keeps the sample's path and adds the slow part of its difference from the lifted
root: that difference smoothed over time in the world twice, by a Gaussian over the valid
frames (invalid frames hold copies of their neighbours and carry no evidence), and each frame
takes from the short one (``lateral_seconds``) its part across its camera's image (x, y), where
the lifted root is accurate, and from the long one (``depth_seconds``) its part along the
viewing axis (z), where the lifted depth carries slow errors.
"""

from __future__ import annotations

import torch

ROW_CHUNK = 2048  # rows of the smoothing kernel built at once (gaussian_smooth)


def gaussian_smooth(values: torch.Tensor, weights: torch.Tensor, sigma_frames: float) -> torch.Tensor:
    """(T, C) values smoothed over time by a Gaussian of ``sigma_frames``, each frame weighted (T,).

    A normalised convolution: at the ends and next to weightless frames the kernel's mass
    that falls on weighted frames divides, so no frame is pulled toward zero.
    """
    if sigma_frames <= 0:
        return values.clone()
    t = torch.arange(values.shape[0], dtype=values.dtype, device=values.device)
    # The kernel is built ROW_CHUNK rows at a time: a 10,000-frame video's whole T x T kernel
    # would take 400 MB (float32); a chunk of rows takes ROW_CHUNK x T.
    parts = []
    for start in range(0, len(t), ROW_CHUNK):
        rows = t[start : start + ROW_CHUNK]
        kernel = torch.exp(-0.5 * ((rows[:, None] - t[None, :]) / sigma_frames) ** 2) * weights[None, :]
        mass = kernel.sum(1, keepdim=True)
        smoothed = kernel @ values / mass.clamp_min(1e-12)
        # a frame with no weighted frame within reach keeps its own value
        parts.append(torch.where(mass > 1e-6, smoothed, values[start : start + ROW_CHUNK]))
    return torch.cat(parts)


def anchored_translation(
    denoised: torch.Tensor, lifted: torch.Tensor, R_w2c: torch.Tensor, valid: torch.Tensor, fps: float,
    lateral_seconds: float, depth_seconds: float,
) -> torch.Tensor:  # fmt: skip
    """(T, 3) the denoised root translation plus the slow part of (lifted - denoised), per camera axis.

    Args:
        denoised, lifted: (T, 3) world root translations [m] of the same body (same betas).
        R_w2c: (T, 3, 3) the cameras the lifted motion was lifted with.
        valid: (T,) frames with observations.
    """
    difference = lifted - denoised
    weights = valid.to(difference.dtype)
    # smoothed in the world (a constant offset passes whole, however the cameras turn), then
    # each frame takes its own camera's x and y from the short kernel and z from the long one
    short = torch.einsum("tij,tj->ti", R_w2c, gaussian_smooth(difference, weights, lateral_seconds * fps))
    long = torch.einsum("tij,tj->ti", R_w2c, gaussian_smooth(difference, weights, depth_seconds * fps))
    correction = torch.einsum("tji,tj->ti", R_w2c, torch.cat([short[:, :2], long[:, 2:]], dim=1))
    return denoised + correction


__all__ = ["anchored_translation", "gaussian_smooth"]
