"""The arithmetic of one denoiser pass, counted from its shape (matrix products only).

A benchmark divides this by the measured time to say how close COIN-SDS runs to the machine's
arithmetic rate: on a CPU its ten denoising passes a step are compute-bound, so no host-side
change can speed them past that rate (docs/fit.md, "Measured (CPU)").  Elementwise work (norms,
activations, softmax, the sinusoidal tables) is left out: it is a few percent of the products'.
One multiply-add counts as 2 FLOPs, as torch.utils.flop_counter counts them.
"""

from __future__ import annotations

from coin_warp.prior.denoiser import DenoiserConfig
from coin_warp.validate import InputError


def _linear(rows: int, n_in: int, n_out: int) -> int:
    return 2 * rows * n_in * n_out


def _blocks(config: DenoiserConfig, batch: int, tokens: int, count: int) -> int:
    """FLOPs of ``count`` encoder blocks on (batch, tokens, width)."""
    W, rows = config.width, batch * tokens
    projections = _linear(rows, W, 3 * W) + _linear(rows, W, W)  # q, k, v in; attention out
    attention = 2 * (2 * batch * tokens * tokens * W)  # q k^T and (softmax) v over all heads
    feed_forward = _linear(rows, W, config.ff_width) + _linear(rows, config.ff_width, W)
    return count * (projections + attention + feed_forward)


def denoiser_flops(config: DenoiserConfig, batch: int, frames: int, control_blocks: int = 0) -> int:
    """FLOPs of one forward pass of the (controlled) denoiser on ``batch`` windows of ``frames``.

    ``control_blocks`` is the control branch's copied blocks (0: the backbone alone).
    """
    for name, value, least in (("batch", batch, 1), ("frames", frames, 1), ("control_blocks", control_blocks, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(f"{name}: expected an int >= {least}, got {value!r}")
    F, W, tokens = config.feature_dim, config.width, frames + 1  # the step token in front
    step_mlp = 2 * _linear(batch, W, W)
    flops = _linear(batch * frames, F, W) + step_mlp + _blocks(config, batch, tokens, config.layers)
    flops += _linear(batch * frames, W, F)  # the output head
    if control_blocks:
        flops += _linear(batch * frames, 2 * F, F) + _linear(batch * frames, 2 * F, W) + step_mlp
        flops += _blocks(config, batch, tokens, control_blocks)
        flops += (control_blocks + 1) * _linear(batch * tokens, W, W)  # the zero-initialised outputs
    return flops


def prior_pass_flops(prior, batch: int, frames: int | None = None, controlled: bool = True) -> int:
    """``denoiser_flops`` of a MotionPrior's denoiser (its window length unless ``frames``)."""
    denoiser = prior.denoiser
    control = denoiser.control.copied_blocks if controlled and denoiser.control is not None else 0
    return denoiser_flops(denoiser.config, batch, frames or prior.window, control)


__all__ = ["denoiser_flops", "prior_pass_flops"]
