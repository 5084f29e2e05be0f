"""Sample motions from a prior and write them where a person can look at them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from coin_warp.motion.kinematics import joint_positions
from coin_warp.prior.render import image_strip, video
from coin_warp.prior.sampling import sample


def write_prior_samples(
    prior,
    out_dir: str | os.PathLike,
    *,
    num: int = 4,
    frames: int | None = None,
    steps: int = 50,
    method: str = "ddpm",
    seed: int = 0,
    device: str = "cpu",
    with_video: bool = True,
) -> dict[str, Path]:
    """Draw ``num`` motions of ``frames`` (default: the prior's window) and write them.

    Writes samples.npz (SMPL parameters, contacts, joints at 30 fps), samples.png (a strip of
    stick figures) and, with ``with_video``, samples.mp4. Returns the paths written.
    """
    frames = frames or prior.window
    features = sample(
        prior.denoiser, prior.schedule, (num, frames, prior.normalizer.mean.numel()), method=method,
        steps=steps, generator=torch.Generator().manual_seed(seed), device=device, progress=True,
    )  # fmt: skip
    with torch.no_grad():
        motion = prior.decode(features)
        joints = joint_positions(motion).cpu().numpy()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {
        k: getattr(motion, k).cpu().numpy().astype(np.float32)
        for k in ("global_orient", "body_pose", "transl", "contacts")
    }
    paths = {"npz": out / "samples.npz", "strip": out / "samples.png"}
    np.savez(paths["npz"], **arrays, betas=np.zeros((num, 10), np.float32), joints=joints, fps=30.0)
    image_strip(joints, arrays["contacts"], paths["strip"])
    if with_video:
        paths["video"] = out / "samples.mp4"
        video(joints, arrays["contacts"], paths["video"])
    return paths
