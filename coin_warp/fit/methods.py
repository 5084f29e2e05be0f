"""The rows of the paper's tables as fit methods: each a named FitConfig, not a fork of the fitter.

| method                          | what it is (paper)                                              |
|---------------------------------|------------------------------------------------------------------|
| ``init``                        | the lifted HybrIK + SLAM motion, no optimisation (Tab. 1's first row) |
| ``no-prior``                    | the data terms alone: no score distillation, no denoised init    |
| ``vanilla-sds``                 | Eq. 3: one denoiser call from t, no control, no inpainting        |
| ``guided-sampling``             | Sec. 4.3: DDIM sampling, the data terms guiding x0 and moving the cameras |
| ``noise-optimization``          | Sec. 4.3: each window's latent noise z_T optimised through the DDIM sampler |
| ``coin-no-controlled-sampling`` | COIN-SDS with the backbone alone (no control branch)              |
| ``coin-no-dynamic-control``     | the control fixed to the initial motion instead of c = H           |
| ``coin-no-soft-inpainting``     | no blending of the observations into x0                           |
| ``coin-no-hsr``                 | no L_HSR (nor its mirror): not in the loss, not in the initial scale |
| ``coin``                        | the full method                                                   |

The two diffusion baselines of Sec. 4.3 change how the motion moves, not the objective: their
stages are of kind "guided" / "noise" (``Stage.kind``, run by ``coin_warp.fit.baselines``),
after the same first stage (gauge and shape) as every other method. Guided sampling is one
stage of the later stages' groups and data terms, its steps the denoising steps; noise
optimisation keeps the later stages as they are, without COIN-SDS, with z_T for the motion.
"""

from __future__ import annotations

from dataclasses import replace

from coin_warp.fit.config import MOTION_STAGE_WEIGHTS, FitConfig, Stage
from coin_warp.validate import InputError


def _without(config: FitConfig, *terms: str) -> FitConfig:
    stages = [replace(s, terms={k: w for k, w in s.terms.items() if k not in terms}) for s in config.stages]
    return replace(config, stages=stages)


def _init(c: FitConfig) -> FitConfig:
    # HybrIK + SLAM as they come (Tab. 1's first row): the lifted motion, neither the prior's
    # denoising of it nor its depth moved to the 2D keypoints (both are the fit's, not HybrIK's)
    return replace(c.with_steps(0), init=replace(c.init, denoise=False, depth_from_keypoints=False))


def _no_prior(c: FitConfig) -> FitConfig:
    # no prior anywhere: neither COIN-SDS nor the denoised init
    return replace(_without(c, "coin_sds"), init=replace(c.init, denoise=False))


def _moves_motion(stage: Stage) -> bool:
    return "motion" in stage.groups


def _guided(c: FitConfig) -> FitConfig:
    """The stages before the motion's as they are, then one guided stage in place of the others.

    It takes the groups and the terms of all of them (the last one's weights where they
    overlap; COIN-SDS left out), the last one's rate (the paper's camera stage: 0.001) and the
    first one's steps, each a denoising step.
    """
    c = _without(c, "coin_sds")
    later = [s for s in c.stages if _moves_motion(s)]
    if not later:
        return c
    groups = tuple(dict.fromkeys(g for s in later for g in s.groups))
    terms: dict[str, float] = {}
    for s in later:
        terms.update(s.terms)
    # The Adam stages' default weights (MOTION_STAGE_WEIGHTS) were chosen for Adam steps; the
    # guidance scale for the first stage's weights: where a weight is that default, it is the
    # first stage's here (at 10x L2D, 4 guided steps raised the data loss), or absent where the
    # first stage has no such term (smooth_local).
    first = next((s for s in c.stages if not _moves_motion(s)), None)
    for name, weight in MOTION_STAGE_WEIGHTS.items():
        if first is not None and terms.get(name) == weight:
            if name in first.terms:
                terms[name] = first.terms[name]
            else:
                del terms[name]
    guided = Stage("guided", groups, later[-1].lr, later[0].steps, terms, kind="guided")
    return replace(c, stages=[s for s in c.stages if not _moves_motion(s)] + [guided])


def _noise(c: FitConfig) -> FitConfig:
    """Every stage that moves the motion moves it through z_T instead; no COIN-SDS."""
    c = _without(c, "coin_sds")
    return replace(c, stages=[replace(s, kind="noise") if _moves_motion(s) else s for s in c.stages])


def _vanilla(c: FitConfig) -> FitConfig:
    return replace(c, sds=replace(c.sds, variant="vanilla"))


def _no_control(c: FitConfig) -> FitConfig:
    return replace(c, sds=replace(c.sds, use_control=False))


def _no_dynamic(c: FitConfig) -> FitConfig:
    return replace(c, sds=replace(c.sds, dynamic_control=False))


def _no_inpainting(c: FitConfig) -> FitConfig:
    return replace(c, sds=replace(c.sds, soft_inpainting=False))


def _no_hsr(c: FitConfig) -> FitConfig:
    return replace(_without(c, "hsr", "hsr_front"), hsr=replace(c.hsr, init_scale=False))


METHODS = {
    "init": _init,
    "no-prior": _no_prior,
    "vanilla-sds": _vanilla,
    "guided-sampling": _guided,
    "noise-optimization": _noise,
    "coin-no-controlled-sampling": _no_control,
    "coin-no-dynamic-control": _no_dynamic,
    "coin-no-soft-inpainting": _no_inpainting,
    "coin-no-hsr": _no_hsr,
    "coin": lambda c: c,
}


def method_config(name: str, base: FitConfig | None = None) -> FitConfig:
    """The FitConfig of method ``name``, built on ``base`` (default: FitConfig())."""
    if name not in METHODS:
        raise InputError(f"method: expected one of {sorted(METHODS)}, got {name!r}")
    config = METHODS[name](base if base is not None else FitConfig())
    return replace(config, method=name)


def parse_methods(text: str) -> list[str]:
    """``"coin,init"`` -> ["coin", "init"], each checked."""
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if not names:
        raise InputError("--methods: expected a comma-separated list of methods, got none")
    for name in names:
        if name not in METHODS:
            raise InputError(f"--methods: {name!r} is not a method (expected among {sorted(METHODS)})")
    return names


__all__ = ["METHODS", "method_config", "parse_methods"]
