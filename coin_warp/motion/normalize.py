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
        # (mean, std) on each (device, dtype) the features come in, copied once: copied every call,
        # a fitting step on a GPU would copy host data each time (a captured CUDA graph cannot)
        self._on: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}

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

    def _stats(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (like.device, like.dtype)
        stats = self._on.get(key)
        if stats is None:
            stats = self._on[key] = (self.mean.to(like), self.std.to(like))
        return stats

    def prepare(self, device, dtype=torch.float32) -> None:
        """Copy the statistics to ``device`` in ``dtype`` now (before any traced or captured step)."""
        self._stats(torch.empty(0, device=device, dtype=dtype))

    def normalize(self, features: torch.Tensor) -> torch.Tensor:
        """(..., D) features -> (features - mean) / std."""
        mean, std = self._stats(features)
        return (features - mean) / std

    def denormalize(self, features: torch.Tensor) -> torch.Tensor:
        """The inverse of ``normalize``."""
        mean, std = self._stats(features)
        return features * std + mean

    def tensors(self) -> dict[str, torch.Tensor]:
        """For saving: {"mean": (D,), "std": (D,)}."""
        return {"mean": self.mean, "std": self.std}
