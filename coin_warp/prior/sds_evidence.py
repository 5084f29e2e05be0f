"""COIN-SDS's evidence: the confidence score S and the visible mask M, shaped like the motion H.

Alg. 1 takes S and M per feature dim; observations come per frame (is the person's root
placed?) and per joint (how sure is the detector of this joint?). ``coin_warp.motion.layout``
is the one translator between the two; this module adds the paper's thresholding and the
checks COIN-SDS needs (S in [0, 1], M binary, both broadcastable to H).
"""

from __future__ import annotations

import torch

from coin_warp.motion.layout import feature_values
from coin_warp.validate import InputError, check_finite, check_range

# Appendix C: "The mask M is defined by thresholding the confidence scores of the detected 2D
# keypoints. The threshold is 0.3." Kept as in the reprojection loss: conf >= threshold counts.
MASK_THRESHOLD = 0.3


def evidence_from_confidences(
    trajectory_conf: torch.Tensor, joints_conf: torch.Tensor, *, threshold: float = MASK_THRESHOLD
) -> tuple[torch.Tensor, torch.Tensor]:
    """Feature-shaped S and M from per-frame and per-joint confidences.

    Args:
        trajectory_conf: (..., T) confidence in [0, 1] that the root translation is observed
            (bool visibility works too: True is 1).
        joints_conf: (..., T, 24) confidence in [0, 1] of each joint's rotation (joint 0: the
            root orientation); contact labels follow their foot joints.
        threshold: a dim is visible (M = 1) where its confidence is >= threshold and > 0.

    Returns:
        S: (..., T, F) float32 confidences; M: (..., T, F) float32 in {0, 1}.
    """
    trajectory_conf, joints_conf = trajectory_conf.to(torch.float32), joints_conf.to(torch.float32)
    for name, value in (("trajectory_conf", trajectory_conf), ("joints_conf", joints_conf)):
        check_finite(name, value)
        check_range(name, value, 0.0, 1.0)
    confidence = feature_values(trajectory_conf, joints_conf)
    mask = ((confidence >= threshold) & (confidence > 0)).to(torch.float32)
    return confidence, mask


def check_evidence(
    confidence: torch.Tensor, mask: torch.Tensor, shape: tuple[int, ...], *, values: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate S and M against the motion's (B, T, F) ``shape``; return both expanded to it.

    ``values=False`` checks only types and shapes: the value checks read the tensors on the
    host (a device sync), so the COIN-SDS term does them once at construction, not every step.
    """
    checked = []
    for name, value in (("confidence", confidence), ("mask", mask)):
        if not isinstance(value, torch.Tensor):
            raise InputError(f"{name}: expected a torch.Tensor broadcastable to {shape}, got {type(value).__name__}")
        try:
            broadcast = torch.broadcast_shapes(value.shape, shape)
        except RuntimeError:
            broadcast = None
        if broadcast != torch.Size(shape):
            raise InputError(f"{name}: expected a shape broadcastable to {shape}, got {tuple(value.shape)}")
        value = value.to(torch.float32)
        if values:
            check_finite(name, value)
        checked.append(value.expand(shape))
    confidence, mask = checked
    if not values:
        return confidence, mask
    check_range("confidence", confidence, 0.0, 1.0)
    if bool(((mask != 0) & (mask != 1)).any()):
        raise InputError(f"mask: expected values 0 or 1, got values in {sorted(set(mask.unique().tolist()))[:6]}")
    return confidence, mask
