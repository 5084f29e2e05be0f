"""The paper's two other ways of using a motion diffusion prior (Sec. 4.3), as kinds of fit stage.

Both change how the motion moves, not what is minimised: the loss is the stage's data terms
from the same ``Objective`` (L2D, L3D, Lsmooth, Lcontact, Lbeta, L_HSR, the camera terms;
no COIN-SDS), and the stage's other groups (gauge, shape, cameras) take Adam steps from the
same gradients. The sampler works on the prior's windows (``WindowPlan``), each in the
canonical frame of the lifted motion's window; the windows are decoded to world motion and
cross-faded back to T frames (``init.blend_motion``) before the objective sees them.

- **Guided sampling** (``Stage.kind = "guided"``): DDIM from Gaussian noise with the
  controlled denoiser, control c = the lifted motion (and M from the keypoint confidences, as
  the denoised init). A stage of ``steps`` steps is ``steps`` denoising steps; at each one,
  with x0 = D(x_n, n, c * M) the clean estimate:

      g   = d(data terms of decode(x0), current cameras) / d x0
      x0 <- x0 - step * g                              the guidance: a gradient step on x0,
                                                         step = guidance_scale, halved while it
                                                         would raise the data terms
      Adam step on the gauge / shape / cameras from the same backward pass
      x_prev = DDIM step (x_n, x0, n -> n_prev)

  The last step lands on clean data: that sample is the motion H.
- **Noise optimisation** (``Stage.kind = "noise"``): each window's motion is
  DDIM(z_T; c = the lifted motion, ``sampler.ddim_steps`` steps) and z_T (B, window, F) is
  optimised with Adam (at ``sampler.noise_lr``), backpropagating through every denoiser call of
  the sampler. z_T starts
  from a DDIM inversion of the lifted motion (``sampler.noise_init = "inversion"``) or from
  Gaussian noise ("random"), and carries over from one noise stage to the next.

The latents (guided sampling's x_n, noise optimisation's z_T) are saved with the fit's
checkpoints (``Run.latents``), so both kinds resume like the Adam stages.
"""

from __future__ import annotations

import math

import torch

from coin_warp.fit import init as fit_init
from coin_warp.fit.config import Stage
from coin_warp.fit.windows import motion_windows
from coin_warp.motion.representation import MotionParams
from coin_warp.prior.sampling import ddim_control_step, denoise, eval_mode, gaussian
from coin_warp.validate import InputError

GUIDED_LATENT = "guided_x"  # x_n of guided sampling, after the last step taken
NOISE_LATENT = "noise_z"  # z_T of noise optimisation
GUIDANCE_BACKTRACKS = 6  # halvings of a guidance step that would raise the data terms (down to 1/64)


class SamplerWindows:
    """The sampler's view of a fit: the control windows, their canonical frames and M.

    Attributes:
        control: (B, window, F) the lifted motion's normalised features (the control c).
        mask: (B, window, F) M, 1 where the keypoints observe a feature (0 on padded slots).
    """

    def __init__(self, run) -> None:
        self.prior, self.plan = run.prior, run.plan
        with torch.no_grad():
            self.control, self.frame = self.prior.encode_world(motion_windows(run.plan, run.lifted))
        _, mask = fit_init.evidence(run.observations, run.plan, device=self.control.device)
        self.mask = mask.to(self.control)

    def motion(self, features: torch.Tensor) -> MotionParams:
        """(B, window, F) normalised features -> the (T, ...) world motion (differentiable)."""
        return fit_init.blend_motion(self.plan, self.prior.decode_world(features, self.frame))

    def denoise(self, x: torch.Tensor, n: int) -> torch.Tensor:
        """x0 = D(x_n, n, c * M) for every window (differentiable in x)."""
        return denoise(self.prior.denoiser, x, n, self.control, self.mask, check_finite=False)

    def ddim_step(self, x: torch.Tensor, n: int, n_prev: int) -> torch.Tensor:
        """DDIM's step n -> n_prev of x with the controlled denoiser (differentiable in x)."""
        step, _ = ddim_control_step(
            self.prior.denoiser, self.prior.schedule, x, n, n_prev, control=self.control, mask=self.mask,
            check_finite=False,
        )  # fmt: skip
        return step

    def noise(self, generator: torch.Generator) -> torch.Tensor:
        """(B, window, F) Gaussian noise from the fit's generator (drawn on its device)."""
        return gaussian(tuple(self.control.shape), generator, self.control.device).to(self.control)


def _step_adam(losses: dict[str, torch.Tensor], optimizer) -> bool:
    """Backward the losses' sum and take the optimiser's step; False when nothing had a gradient."""
    if not losses:
        return False
    total = sum(losses.values())
    if not total.requires_grad:
        return False
    total.backward()
    if optimizer is not None:
        optimizer.step()
    return True


def _detached(losses: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: value.detach() for name, value in losses.items()}


class GuidedSampling:
    """One guided-sampling stage: ``stage.steps`` guided DDIM steps from noise to the motion."""

    def __init__(self, run, stage: Stage, index: int, *, resume: bool) -> None:
        schedule = run.prior.schedule
        if stage.steps > schedule.num_steps:
            raise InputError(
                f"stages.{index}.steps: each step of a guided stage is a denoising step, so at most the prior's "
                f"{schedule.num_steps}; got {stage.steps}"
            )
        self.run, self.stage, self.windows = run, stage, SamplerWindows(run)
        self.scale = float(run.config.sampler.guidance_scale)
        self.pairs = schedule.ddim_timesteps(stage.steps) if stage.steps else []
        if resume:
            if GUIDED_LATENT not in run.latents:
                raise InputError(f"checkpoint: a guided stage resumed mid-way needs its latent {GUIDED_LATENT!r}")
            run.latents[GUIDED_LATENT] = run.latents[GUIDED_LATENT].to(self.windows.control)
        else:
            run.latents[GUIDED_LATENT] = self.windows.noise(run.generator)

    def parameters(self, params: list[torch.Tensor]) -> list[torch.Tensor]:
        """The Adam parameters: the stage's groups without the motion (the sampler makes it)."""
        motion = {id(p) for p in self.run.variables.group("motion")}
        return [p for p in params if id(p) not in motion]

    def step(self, step: int, optimizer) -> dict[str, torch.Tensor]:
        """Denoising step ``step``: x0, its data terms, the guidance, Adam on the cameras, x_prev.

        Returns the weighted data terms of this step's x0 before its guidance (detached).
        """
        n, n_prev = self.pairs[step]
        x = self.run.latents[GUIDED_LATENT]
        with torch.no_grad(), eval_mode(self.run.prior.denoiser):
            x0 = self.windows.denoise(x, n)
        x0 = x0.detach().requires_grad_(True)
        if optimizer is not None:
            optimizer.zero_grad(set_to_none=True)
        losses = self.run.objective(self.stage, motion=self.windows.motion(x0))
        guided = x0.detach()
        total = sum(losses.values()) if losses else None
        if total is not None and total.requires_grad:
            total.backward()
            if self.scale > 0 and x0.grad is not None:
                guided = self.guide(guided, x0.grad, float(total.detach()))
            if optimizer is not None:
                optimizer.step()  # after the guidance's trials, which score the cameras it was given
        with torch.no_grad():
            self.run.latents[GUIDED_LATENT] = self.run.prior.schedule.ddim_step(x, guided, n, n_prev)
            self.run.variables.set_motion(self.windows.motion(guided))
        return _detached(losses)

    @torch.no_grad()
    def guide(self, x0: torch.Tensor, gradient: torch.Tensor, before: float) -> torch.Tensor:
        """x0 - step g, step = guidance_scale halved until the data terms do not rise (backtracking).

        The terms are steep in some feature directions (a full step can raise them a
        hundredfold on the tiny test prior); after ``GUIDANCE_BACKTRACKS`` halvings x0 stays.
        """
        step = self.scale
        for _ in range(GUIDANCE_BACKTRACKS + 1):
            trial = x0 - step * gradient
            after = float(sum(self.run.objective(self.stage, motion=self.windows.motion(trial)).values()))
            if math.isfinite(after) and after <= before:
                return trial
            step *= 0.5
        return x0

    def finish(self) -> None:
        """Nothing left to do: the last step's x0 is the sample, already the variables' motion."""


class NoiseOptimization:
    """One noise-optimisation stage: Adam on z_T (and the other groups) through the DDIM sampler."""

    def __init__(self, run, stage: Stage, index: int, *, resume: bool) -> None:
        schedule = run.prior.schedule
        steps = run.config.sampler.ddim_steps
        if steps > schedule.num_steps:
            raise InputError(
                f"sampler.ddim_steps: expected at most the prior's {schedule.num_steps} steps, got {steps}"
            )
        self.run, self.stage, self.windows = run, stage, SamplerWindows(run)
        self.pairs = schedule.ddim_timesteps(steps)
        z = run.latents.get(NOISE_LATENT)
        if z is None:
            z = self.invert(run.generator) if run.config.sampler.noise_init == "inversion" else None
            z = self.windows.noise(run.generator) if z is None else z
        self.z = z.detach().to(self.windows.control).clone().requires_grad_(True)
        run.latents[NOISE_LATENT] = self.z  # saved with each checkpoint, carried to the next noise stage
        self.stepped = False

    def parameters(self, params: list[torch.Tensor]) -> list[dict]:
        """Adam's parameter groups: z_T at ``sampler.noise_lr``, then the stage's groups without the motion.

        (The other groups take the stage's rate, Adam's default for a group without its own.)
        """
        motion = {id(p) for p in self.run.variables.group("motion")}
        others = [p for p in params if id(p) not in motion]
        groups = [{"params": [self.z], "lr": float(self.run.config.sampler.noise_lr)}]
        return groups + ([{"params": others}] if others else [])

    def sample(self, z: torch.Tensor) -> torch.Tensor:
        """(B, window, F) DDIM(z_T) with the controlled denoiser, differentiable in z_T."""
        x = z
        with eval_mode(self.run.prior.denoiser):
            for n, n_prev in self.pairs:
                x = self.windows.ddim_step(x, n, n_prev)
        return x  # the last step goes to index -1: its x0

    @torch.no_grad()
    def invert(self, generator: torch.Generator) -> torch.Tensor:
        """z_T whose DDIM sample is close to the lifted motion: DDIM's steps run backwards.

        The prior predicts x0, so the clean motion alone does not say which noise it came
        from: the lowest step's latent is the lifted motion noised with a draw from the
        fit's generator; each step up then keeps the denoiser's (x0, eps) decomposition of the
        current latent and re-noises it to the next level (the sampler's step, reversed).
        """
        schedule = self.run.prior.schedule
        ladder = list(reversed(self.pairs))  # (lowest, -1), then upwards
        lowest = ladder[0][0]
        x = schedule.q_sample(self.windows.control, lowest, self.windows.noise(generator))
        with eval_mode(self.run.prior.denoiser):
            for upper, lower in ladder[1:]:
                x = self.windows.ddim_step(x, lower, upper)
        return x

    def step(self, step: int, optimizer) -> dict[str, torch.Tensor]:
        """One Adam step on z_T and the stage's other groups; returns the data terms before it."""
        if optimizer is not None:
            optimizer.zero_grad(set_to_none=True)
        motion = self.windows.motion(self.sample(self.z))
        losses = self.run.objective(self.stage, motion=motion)
        _step_adam(losses, optimizer)
        with torch.no_grad():
            self.run.variables.set_motion(motion)  # copied without a graph
        self.stepped = True
        return _detached(losses)

    def finish(self) -> None:
        """The motion of the last z_T (the steps left the one before the last update)."""
        if self.stepped:
            with torch.no_grad():
                self.run.variables.set_motion(self.windows.motion(self.sample(self.z)))


KINDS = {"guided": GuidedSampling, "noise": NoiseOptimization}


def sampler_stage(run, stage: Stage, index: int, *, resume: bool):
    """The driver of a "guided" or "noise" stage (``Stage.kind``), built at the stage's start.

    ``resume``: the stage continues mid-way from a checkpoint (its latent in ``run.latents``).
    The fit's model check (``fitter._models``) has refused a prior without a control branch.
    """
    return KINDS[stage.kind](run, stage, index, resume=resume)


__all__ = ["GUIDED_LATENT", "KINDS", "NOISE_LATENT", "GuidedSampling", "NoiseOptimization", "sampler_stage"]
