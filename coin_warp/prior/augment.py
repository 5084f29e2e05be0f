"""The control branch's training augmentation: noisy conditions and random occlusion masks.

Per the paper's appendix: Gaussian noise on the condition (root orientation 0.05, body
pose 0.01, translation 0.1, in feature units: 6D components and metres) and masks -- all
global trajectory hidden with p = 0.5, the root orientation with p = 0.5 independently,
the lower body with p = 0.2, the whole local pose with p = 0.2, and with p = 0.5 random
body joints, each with p = 0.3.  A mask holds for the whole window, as the paper describes;
the control branch still sees a full (B, T, F) mask, so COIN-SDS can pass per-frame masks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from coin_warp.body.skeleton import NUM_JOINTS
from coin_warp.motion import layout
from coin_warp.motion.normalize import FeatureNormalizer


@dataclass
class AugmentationConfig:
    """Noise stds (feature units) and mask probabilities of the control branch's training augmentation."""

    noise_root_orient: float = 0.05
    noise_body_pose: float = 0.01
    noise_transl: float = 0.1  # [m]
    p_mask_trajectory: float = 0.5
    p_mask_root_orient: float = 0.5
    p_mask_lower_body: float = 0.2
    p_mask_local_pose: float = 0.2
    p_mask_random_joints: float = 0.5
    p_mask_each_joint: float = 0.3

    def to_dict(self) -> dict:
        """The settings as a plain dict."""
        return asdict(self)


def condition_noise_std(config: AugmentationConfig) -> torch.Tensor:
    """(FEATURE_DIM,) noise std per dim in feature units (contacts get none)."""
    std = torch.zeros(layout.FEATURE_DIM)
    std[layout.TRANSL] = config.noise_transl
    std[layout.ROOT_ORIENT] = config.noise_root_orient
    std[layout.BODY_POSE] = config.noise_body_pose
    return std


def noisy_condition(
    x0: torch.Tensor,
    normalizer: FeatureNormalizer,
    config: AugmentationConfig,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """(B, T, F) normalised clean features -> the same plus the appendix's noise, normalised."""
    std = condition_noise_std(config).to(x0) / normalizer.std.to(x0)
    noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
    return x0 + noise * std


def random_visibility(
    batch: int, config: AugmentationConfig, generator: torch.Generator | None = None, device="cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw the appendix's occlusions for ``batch`` windows.

    Returns:
        trajectory_visible: (B,) bool.
        joints_visible: (B, 24) bool (joint 0: the root orientation).
    """
    draw = lambda *shape: torch.rand(shape, generator=generator, device=device)  # noqa: E731
    hide_trajectory = draw(batch) < config.p_mask_trajectory
    hide_root = draw(batch) < config.p_mask_root_orient
    hide_lower = draw(batch) < config.p_mask_lower_body
    hide_pose = draw(batch) < config.p_mask_local_pose
    random_joints = draw(batch) < config.p_mask_random_joints
    hide_joint = (draw(batch, NUM_JOINTS - 1) < config.p_mask_each_joint) & random_joints[:, None]
    lower = torch.zeros(NUM_JOINTS - 1, dtype=torch.bool, device=device)
    lower[torch.tensor(layout.LOWER_BODY_JOINTS, device=device) - 1] = True
    hide_body = hide_pose[:, None] | (hide_lower[:, None] & lower) | hide_joint
    joints_visible = torch.cat([~hide_root[:, None], ~hide_body], dim=1)
    return ~hide_trajectory, joints_visible


def random_feature_mask(
    batch: int, frames: int, config: AugmentationConfig, generator: torch.Generator | None = None, device="cpu"
) -> torch.Tensor:
    """(B, T, FEATURE_DIM) float 0/1 mask of the appendix's occlusions, constant over each window."""
    trajectory, joints = random_visibility(batch, config, generator, device)
    mask = layout.feature_mask(trajectory[:, None], joints[:, None, :])  # (B, 1, F)
    return mask.expand(batch, frames, layout.FEATURE_DIM)
