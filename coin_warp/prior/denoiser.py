"""The motion diffusion model: an MDM-style transformer encoder that predicts x0.

As in MDM (Tevet et al. 2023): each frame's features are projected to the model width,
the diffusion step becomes one extra token (sinusoidal embedding + MLP) in front of the
frames, sinusoidal positions are added, a stack of transformer encoder blocks mixes the
sequence, and a linear head reads the clean motion x0 back from the frame tokens.  We use
pre-norm blocks (with a final LayerNorm), which train faster and more stably than MDM's
post-norm ones at this size.

The network knows tensors of normalised features, not SMPL (coin_warp.motion translates).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from coin_warp.validate import InputError, check_tensor


@dataclass
class DenoiserConfig:
    """Shape of the denoiser (saved beside its weights as JSON)."""

    feature_dim: int = 151
    width: int = 256
    layers: int = 8
    heads: int = 4
    ff_width: int = 1024
    dropout: float = 0.1

    def to_dict(self) -> dict:
        """The settings as a plain dict."""
        return asdict(self)


def sinusoidal_embedding(positions: torch.Tensor, width: int) -> torch.Tensor:
    """(...,) positions or step indices -> (..., width) [sin | cos] features (Vaswani et al.)."""
    half = width // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=positions.device) / half)
    angles = positions.to(torch.float32)[..., None] * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class TimestepEmbedding(nn.Module):
    """Step index n -> (B, width) token: sinusoidal features through a 2-layer MLP (MDM)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, n: torch.Tensor) -> torch.Tensor:
        """(B,) step indices -> (B, width) step embeddings."""
        return self.mlp(sinusoidal_embedding(n, self.width))


def step_and_frame_tokens(frame_embedding: torch.Tensor, step_embedding: torch.Tensor) -> torch.Tensor:
    """(B, T, W) frame embeddings and (B, W) step embedding -> (B, T + 1, W) sequence.

    The step token comes first; sinusoidal positions are added.
    """
    B, T, W = frame_embedding.shape
    sequence = torch.cat([step_embedding[:, None, :], frame_embedding], dim=1)
    positions = sinusoidal_embedding(torch.arange(T + 1, device=sequence.device), W).to(sequence.dtype)
    return sequence + positions


def encoder_block(config: DenoiserConfig) -> nn.TransformerEncoderLayer:
    """One pre-norm GELU transformer encoder layer (batch first) of the config's sizes."""
    return nn.TransformerEncoderLayer(
        config.width,
        config.heads,
        config.ff_width,
        config.dropout,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )


class MotionDenoiser(nn.Module):
    """D(x_n, n) -> x0 on (B, T, F) normalised motion features.

    ``block_residuals`` (from a control branch) are added to the outputs of the last
    ``len(block_residuals)`` encoder blocks, each (B, T + 1, width) (the step token first).
    """

    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        if config.width % config.heads or config.width % 2:
            raise InputError(f"width: expected an even multiple of heads = {config.heads}, got {config.width}")
        self.config = config
        self.input_proj = nn.Linear(config.feature_dim, config.width)
        self.time_embed = TimestepEmbedding(config.width)
        self.blocks = nn.ModuleList(encoder_block(config) for _ in range(config.layers))
        self.final_norm = nn.LayerNorm(config.width)
        self.output_proj = nn.Linear(config.width, config.feature_dim)

    def check_inputs(self, x_t: torch.Tensor, n: torch.Tensor | int, finite: bool = True) -> torch.Tensor:
        """Validate (B, T, F) features and broadcast the step index to (B,) int64.

        ``finite=False`` skips the NaN/inf scan (a device sync): for the training loop,
        whose inputs are its own.
        """
        check_tensor("x_t", x_t, (None, None, self.config.feature_dim), finite=finite)
        n = torch.as_tensor(n, device=x_t.device).long()
        if n.ndim == 0:
            n = n.expand(x_t.shape[0])
        if n.shape != (x_t.shape[0],):
            raise InputError(f"n: expected a step index per window, shape ({x_t.shape[0]},), got {tuple(n.shape)}")
        return n

    def forward(
        self,
        x_t: torch.Tensor,
        n: torch.Tensor | int,
        block_residuals: list[torch.Tensor] | None = None,
        *,
        check_finite: bool = True,
    ) -> torch.Tensor:
        """Predict the clean features x0 from x_t at step n.

        Args: x_t (B, T, F) noisy normalised features; n (B,) or scalar step index.
        Returns: (B, T, F) predicted clean features x0.
        """
        n = self.check_inputs(x_t, n, check_finite)
        h = step_and_frame_tokens(self.input_proj(x_t), self.time_embed(n))
        residuals = block_residuals or []
        if len(residuals) > len(self.blocks):
            raise InputError(f"block_residuals: expected at most {len(self.blocks)}, got {len(residuals)}")
        first_controlled = len(self.blocks) - len(residuals)
        for i, block in enumerate(self.blocks):
            h = block(h)
            if i >= first_controlled:
                h = h + residuals[i - first_controlled]
        return self.output_proj(self.final_norm(h[:, 1:]))
