"""Sampling loops around the (controlled) denoiser: DDIM and DDPM, with optional control.

The one reusable piece is ``ddim_control_step``: denoise x_n with the controlled denoiser,
then take the schedule's step.  COIN-SDS (``coin_warp.prior.sds``) runs the same step with
its soft inpainting between the two halves, calling the denoiser with a step index per window
and then ``NoiseSchedule.ddim_step``.
"""

from __future__ import annotations

import contextlib

import torch
from tqdm.auto import tqdm

from coin_warp.prior.control import ControlledDenoiser
from coin_warp.prior.schedule import NoiseSchedule
from coin_warp.validate import InputError

SAMPLING_METHODS = ("ddim", "ddpm")


@contextlib.contextmanager
def eval_mode(module: torch.nn.Module):
    """``module`` in eval mode (no dropout) inside the block, and in the mode it had after it."""
    was_training = module.training
    module.eval()
    try:
        yield module
    finally:
        module.train(was_training)


def denoise(
    denoiser: ControlledDenoiser,
    x_t: torch.Tensor,
    n: int,
    control: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    *,
    check_finite: bool = True,
) -> torch.Tensor:
    """x0 = D_{phi, phi_c}(x_n, n, c * M) for a batch at one step index n: (B, T, F) -> (B, T, F).

    ``check_finite``: False skips the denoiser's NaN/inf scans of its inputs (device syncs).
    """
    steps = torch.full((x_t.shape[0],), int(n), dtype=torch.int64, device=x_t.device)
    return denoiser(x_t, steps, control, mask, check_finite=check_finite)


def ddim_control_step(
    denoiser: ControlledDenoiser,
    schedule: NoiseSchedule,
    x_t: torch.Tensor,
    n: int,
    n_prev: int,
    *,
    control: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    eta: float = 0.0,
    noise: torch.Tensor | None = None,
    check_finite: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One controlled denoising step n -> n_prev.

    Returns:
        x_prev: (B, T, F) latent at n_prev (the clean estimate when n_prev = -1).
        x0: (B, T, F) the denoiser's x0 prediction at n.
    """
    x0 = denoise(denoiser, x_t, n, control, mask, check_finite=check_finite)
    return schedule.ddim_step(x_t, x0, n, n_prev, eta=eta, noise=noise), x0


def draw_device(generator: torch.Generator | None, device) -> torch.device:
    """Where random draws are made: on the generator's device (None: torch's default generator of ``device``).

    A CUDA generator draws on the GPU, so a step takes no host work and no copy for its noise;
    a CPU generator draws on the host (the same numbers whichever device runs the fit).
    """
    return torch.device(device) if generator is None else generator.device


def gaussian(shape, generator: torch.Generator | None, device, dtype=torch.float32) -> torch.Tensor:
    """Standard normal draws of ``shape`` from ``generator``, on ``device``."""
    return torch.randn(shape, generator=generator, dtype=dtype, device=draw_device(generator, device)).to(device)


@torch.no_grad()
def sample(
    denoiser: ControlledDenoiser,
    schedule: NoiseSchedule,
    shape: tuple[int, int, int],
    *,
    method: str = "ddim",
    steps: int = 50,
    start: int | None = None,
    x_start: torch.Tensor | None = None,
    control: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    device="cpu",
    progress: bool = False,
) -> torch.Tensor:
    """Draw (B, T, F) normalised motions.

    Args:
        shape: (B, T, F) of the samples.
        method: "ddim" (deterministic, ``steps`` denoiser calls) or "ddpm" (every step
            from ``start`` down, with DDPM's posterior noise).
        start: first step index (default N - 1, pure noise); with ``x_start`` the latent
            x_start at that step (e.g. a noised motion, to denoise from t = 0.5).
        control, mask: (B, T, F) normalised control signal and 0/1 mask, or None.
        generator: the noise's generator (``gaussian``: a CPU one gives the same samples on every
            device; one on the GPU draws there).
    """
    if method not in SAMPLING_METHODS:
        raise InputError(f"method: expected one of {SAMPLING_METHODS}, got {method!r}")
    start = schedule.num_steps - 1 if start is None else start
    draw = lambda: gaussian(shape, generator, device)  # noqa: E731
    x = draw() if x_start is None else x_start.to(device)
    if tuple(x.shape) != tuple(shape):
        raise InputError(f"x_start: expected shape {tuple(shape)}, got {tuple(x.shape)}")
    if method == "ddim":
        pairs, eta = schedule.ddim_timesteps(steps, start), 0.0
    else:
        pairs, eta = [(n, n - 1) for n in range(start, -1, -1)], 1.0
    with eval_mode(denoiser):
        for n, n_prev in tqdm(pairs, desc=f"{method} sampling", unit="step", disable=not progress, leave=False):
            noise = draw() if eta > 0 and n_prev >= 0 else None
            x, _ = ddim_control_step(
                denoiser,
                schedule,
                x,
                n,
                n_prev,
                control=control,
                mask=mask,
                eta=eta if noise is not None else 0.0,
                noise=noise,
            )
    return x
