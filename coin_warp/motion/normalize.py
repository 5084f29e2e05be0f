"""Per-dimension feature normalisation (zero mean, unit spread), fitted on training windows."""

from __future__ import annotations

import torch

from coin_warp.motion.layout import FEATURE_DIM
from coin_warp.validate import InputError, check_tensor


class FeatureNormalizer:
    """x_norm = (x - mean) / std, per feature dim.

    std has a floor (``min_std``): dims nearly constant in the training data (a joint the
    corpus never bends) would otherwise blow small deviations up into huge normalised values.
    """

    def __init__(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        check_tensor("mean", mean, (FEATURE_DIM,))
        check_tensor("std", std, (FEATURE_DIM,))
        if bool((std <= 0).any()):
            raise InputError("std: expected positive values")
        self.mean = mean.detach().to(torch.float32)
        self.std = std.detach().to(torch.float32)

    @classmethod
    def fit(cls, features: torch.Tensor, *, min_std: float = 0.02) -> FeatureNormalizer:
        """Statistics of (..., FEATURE_DIM) features (every leading dim pooled)."""
        flat = check_tensor("features", features, (None,) * (features.ndim - 1) + (FEATURE_DIM,)).reshape(
            -1, FEATURE_DIM
        )
        if flat.shape[0] < 2:
            raise InputError(f"features: expected at least 2 frames to fit statistics, got {flat.shape[0]}")
        flat = flat.to(torch.float64)
        return cls(flat.mean(0).float(), flat.std(0).clamp_min(min_std).float())

    def normalize(self, features: torch.Tensor) -> torch.Tensor:
        """(..., D) features -> (features - mean) / std."""
        return (features - self.mean.to(features)) / self.std.to(features)

    def denormalize(self, features: torch.Tensor) -> torch.Tensor:
        """The inverse of ``normalize``."""
        return features * self.std.to(features) + self.mean.to(features)

    def tensors(self) -> dict[str, torch.Tensor]:
        """For saving: {"mean": (D,), "std": (D,)}."""
        return {"mean": self.mean, "std": self.std}
