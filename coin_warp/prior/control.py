"""The ControlNet-style control branch and the controlled denoiser D_{phi, phi_c} (Eq. 6).

Per the paper's appendix: a trainable copy of the backbone's first 4 encoder blocks; the
condition [c * M, M] is encoded by a zero-initialised layer and concatenated with the
latent motion H_t; the branch's 5 outputs (its input sequence and each copied block's
output) pass through 5 zero-initialised layers and are added to the outputs of the
backbone's last 5 blocks.  Zero-initialised layers make an untrained branch an exact
no-op, so control training starts from the pre-trained model (ControlNet, Zhang et al. 2023).
Frame-wise linear layers play the role of ControlNet's 1x1 "zero convolutions".
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from coin_warp.prior.denoiser import MotionDenoiser, step_and_frame_tokens
from coin_warp.validate import InputError, check_tensor


def zero_linear(width_in: int, width_out: int) -> nn.Linear:
    """A ``width_in`` -> ``width_out`` linear layer whose weight and bias start at zero."""
    layer = nn.Linear(width_in, width_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class ControlBranch(nn.Module):
    """phi_c: (x_n, n, c * M, M) -> residuals for the backbone's last blocks.

    Args:
        backbone: the pre-trained denoiser; its first ``copied_blocks`` blocks, input
            projection and step embedding are copied (the branch starts as a clone).
        copied_blocks: 4 in the paper; the branch emits ``copied_blocks + 1`` residuals.
    """

    def __init__(self, backbone: MotionDenoiser, copied_blocks: int = 4) -> None:
        super().__init__()
        cfg = backbone.config
        if not 1 <= copied_blocks < cfg.layers:
            raise InputError(
                f"copied_blocks: expected 1..{cfg.layers - 1} for a {cfg.layers}-block backbone, got {copied_blocks}"
            )
        F = cfg.feature_dim
        self.copied_blocks = copied_blocks
        # Condition [c * M, M] (2F per frame) -> F by a zero-initialised layer, then
        # concatenated with H_n.  The input projection sees [H_n, encoded condition]; both
        # halves start as the backbone's projection, so the branch's input is the backbone's
        # at initialisation and gradients reach the zero layer from the first step.
        self.condition_encoder = zero_linear(2 * F, F)
        self.input_proj = nn.Linear(2 * F, cfg.width)
        with torch.no_grad():
            w, b = backbone.input_proj.weight, backbone.input_proj.bias
            self.input_proj.weight.copy_(torch.cat([w, w], dim=1))
            self.input_proj.bias.copy_(b)
        self.time_embed = copy.deepcopy(backbone.time_embed)
        self.blocks = nn.ModuleList(copy.deepcopy(backbone.blocks[i]) for i in range(copied_blocks))
        self.zero_outputs = nn.ModuleList(zero_linear(cfg.width, cfg.width) for _ in range(copied_blocks + 1))

    def forward(
        self, x_t: torch.Tensor, n: torch.Tensor, control: torch.Tensor, mask: torch.Tensor
    ) -> list[torch.Tensor]:
        """The control branch's block residuals for the backbone.

        x_t, control, mask: (B, T, F) normalised features and 0/1 mask; n: (B,) step.
        Returns ``copied_blocks + 1`` tensors (B, T + 1, width).
        """
        condition = self.condition_encoder(torch.cat([control * mask, mask], dim=-1))
        h = step_and_frame_tokens(self.input_proj(torch.cat([x_t, condition], dim=-1)), self.time_embed(n))
        outputs = [self.zero_outputs[0](h)]
        for block, zero in zip(self.blocks, self.zero_outputs[1:], strict=False):
            h = block(h)
            outputs.append(zero(h))
        return outputs


class ControlledDenoiser(nn.Module):
    """D_{phi, phi_c}(H_n, n, c * M): the frozen backbone guided by the control branch.

    Without a control signal it is the backbone alone (the unconditioned prior).
    """

    def __init__(self, backbone: MotionDenoiser, control: ControlBranch | None = None) -> None:
        super().__init__()
        self.backbone = backbone
        self.control = control

    @property
    def config(self):
        """The backbone's ``DenoiserConfig``."""
        return self.backbone.config

    def forward(
        self,
        x_t: torch.Tensor,
        n: torch.Tensor | int,
        control: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        *,
        check_finite: bool = True,
    ) -> torch.Tensor:
        """Predict x0 from x_t at step n, steered by the control branch when ``control`` is given.

        Args:
            x_t: (B, T, F) noisy normalised features.
            n: (B,) or scalar step index.
            control: (B, T, F) normalised control signal c (only c * M is used), or None.
            mask: (B, T, F) 1 where c is observed; required with ``control``.
            check_finite: False skips the NaN/inf scans (device syncs) in the training loop.

        Returns:
            (B, T, F) predicted x0.
        """
        n = self.backbone.check_inputs(x_t, n, check_finite)
        if control is None:
            return self.backbone(x_t, n, check_finite=check_finite)
        if self.control is None:
            raise InputError("control: this denoiser has no control branch; pass control=None")
        if mask is None:
            raise InputError("mask: expected a (B, T, F) visibility mask with the control signal")
        check_tensor("control", control, tuple(x_t.shape), finite=check_finite)
        check_tensor("mask", mask, tuple(x_t.shape), finite=check_finite)
        mask = mask.to(x_t.dtype)
        return self.backbone(x_t, n, self.control(x_t, n, control, mask), check_finite=False)
