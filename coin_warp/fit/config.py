"""Everything a fit depends on, as one typed tree (loaded and overridden by ``coin_warp.config``).

A stage is data: the variable groups it optimises, its learning rate and step count, and
its objective as ``{term name: weight}``. The fitter runs the stages in order and never
branches on which stage it is in, so a baseline or an ablation of the paper is a
different tree (``coin_warp.fit.methods``), not a fork of the loop.

    config = FitConfig()                                  # the paper's schedule, our weights
    config = FitConfig.paper(steps=(60, 60, 60))          # the same with fewer steps
    config = load_config(FitConfig, "run/config.json", ["stages.2.terms.hsr=0"])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from coin_warp.fit.ground import GROUND_SECONDS
from coin_warp.validate import InputError

# Variable groups (coin_warp.fit.variables.GROUPS) in the order the paper's stages add them.
GROUP_NAMES = ("gauge", "shape", "motion", "cameras")
# Loss terms the objective knows (coin_warp.fit.objective.TERMS).
TERM_NAMES = (
    "2d", "3d", "contact", "smooth", "smooth_local", "beta", "coin_sds", "hsr", "hsr_front", "camera_smooth",
    "camera_anchor",
)  # fmt: skip
# Default weights (the paper gives none). Chosen so that at a typical init each weighted term
# is O(0.1..1): L2D sums a Geman-McClure (sigma 100 px) over keypoints, ~1e3 per frame at
# ~10 px errors; L3D and Lcontact are squared metres per frame; Lsmooth squared joint
# accelerations [m/frame^2]^2; COIN-SDS is a mean over normalised features. By gradient,
# not value, COIN-SDS at 1 pulled a few thousandths as hard as the data terms at the denoised
# init (scripts/term_gradients.py), so it is 10: on eight own sequences that beat 1 and 100
# (docs/fit.md, "The 3D detector's failures, and how hard each term pulls").
DEFAULT_WEIGHTS = {
    "2d": 1e-3,
    "3d": 10.0,
    "contact": 100.0,
    "smooth": 10.0,
    "beta": 1e-2,
    "coin_sds": 10.0,
    "hsr": 1.0,
    "hsr_front": 0.0,  # not in the paper: L_HSR's mirror for seen points (coin_warp.fit.scene_front)
    "smooth_local": 0.0,  # not in the paper: Lsmooth of the root-relative joints; 100 in stages 2-3 (below)
    "camera_smooth": 100.0,
    "camera_anchor": 100.0,
}
# Where the stages that move the motion (2 and 3) weigh a term otherwise. L2D is the evidence
# that is not biased the way the 3D detector is (whose trunk errs most at the sequence's start,
# and which L3D pulls the pose toward): at 1e-2 there, on six tuning and eight fresh sequences of
# our own, W-MPJPE fell by a quarter and PA-MPJPE by 6 mm on the fresh ones' mean (docs/fit.md,
# "L2D's weight in stages 2 and 3"). Stage 1 moves only the gauge and the shape and keeps 1e-3.
# The heavier L2D also pulls each frame toward its own noisy keypoints (ACCEL doubled); Lsmooth
# of the root-relative joints at 100 takes that back without slowing the root's path: on twelve
# own sequences PA-MPJPE and ACCEL fell on all twelve, WA-MPJPE on all but none rose (docs/fit.md,
# "Lsmooth of the local pose"). Not in the paper. With both, L3D at 3 (not 10) lets the prior
# hold the pose the 3D detector's slowly varying bias pulls on: PA-MPJPE fell on all twelve
# (17.9 -> 13.6 mm mean), WA-MPJPE on all twelve, and on motions played faster or slower and
# under a scale 25 % low as well (docs/fit.md, "L3D's weight with the local Lsmooth").
MOTION_STAGE_WEIGHTS = {"2d": 1e-2, "3d": 3.0, "smooth_local": 100.0}
# The terms of each paper stage: COIN-SDS depends only on H, which stage 1 does not optimise;
# the camera terms only on the corrections, which only stage 3 optimises.
_STAGE_TERMS = (
    ("2d", "3d", "contact", "smooth", "beta", "hsr", "hsr_front"),
    ("2d", "3d", "contact", "smooth", "smooth_local", "beta", "hsr", "hsr_front", "coin_sds"),
    ("2d", "3d", "contact", "smooth", "smooth_local", "beta", "hsr", "hsr_front", "coin_sds", "camera_smooth",
     "camera_anchor"),
)  # fmt: skip
_STAGE_GROUPS = (("gauge", "shape"), ("gauge", "shape", "motion"), ("gauge", "shape", "motion", "cameras"))


# How a stage moves the motion (coin_warp.fit.baselines): "adam" optimises the motion variables
# directly (COIN and its ablations); "guided" samples the motion with the controlled denoiser,
# the objective's gradients guiding each denoising step; "noise" optimises each window's latent
# noise through the DDIM sampler. In every kind the other groups take Adam steps.
STAGE_KINDS = ("adam", "guided", "noise")
NOISE_INITS = ("inversion", "random")  # noise optimisation's start (SamplerConfig.noise_init)


COMPILE_MODES = ("auto", "eager", "default", "reduce-overhead", "cudagraphs", "aot_eager", "graph")  # FitConfig.compile
REPLAYING_MODES = ("reduce-overhead", "cudagraphs", "graph")  # the COMPILE_MODES that replay CUDA graphs
TRACING_MODES = ("default", "reduce-overhead", "cudagraphs", "aot_eager")  # those that go through torch.compile


@dataclass
class Stage:
    """One stage: ``steps`` steps at ``lr`` over ``groups``, minimising sum(weight x term).

    ``kind`` (STAGE_KINDS): "adam" steps every group's variables; "guided" and "noise" make the
    motion with the prior's sampler (the "motion" group then stands for it) and step the other
    groups with Adam from the same gradients. A guided stage's steps are its denoising steps.
    """

    name: str
    groups: tuple[str, ...]
    lr: float
    steps: int
    terms: dict[str, float]
    kind: str = "adam"

    def active_terms(self) -> dict[str, float]:
        """The terms that count: a weight of 0 drops a term entirely (it is not evaluated)."""
        return {name: float(w) for name, w in self.terms.items() if float(w) > 0}


def paper_stages(steps=(500, 500, 500), lrs=(0.01, 0.01, 0.001), weights: dict | None = None) -> list[Stage]:
    """The paper's three stages (appendix C) with ``weights`` for every stage.

    The default is DEFAULT_WEIGHTS, with MOTION_STAGE_WEIGHTS in stages 2 and 3; a term named in
    ``weights`` takes that weight in every stage.
    """
    given = dict(weights or {})
    weights = {**DEFAULT_WEIGHTS, **given}
    motion_weights = {**weights, **{n: w for n, w in MOTION_STAGE_WEIGHTS.items() if n not in given}}
    by_stage = (weights, motion_weights, motion_weights)
    unknown = sorted(set(weights) - set(TERM_NAMES))
    if unknown:
        raise InputError(f"weights: unknown terms {unknown} (expected names among {sorted(TERM_NAMES)})")
    if len(tuple(steps)) != 3 or len(tuple(lrs)) != 3:
        raise InputError(f"steps, lrs: expected 3 values each (one per stage), got {steps!r}, {lrs!r}")
    return [
        Stage(f"stage{i + 1}", _STAGE_GROUPS[i], float(lrs[i]), int(steps[i]), {n: w[n] for n in _STAGE_TERMS[i]})
        for i, w in enumerate(by_stage)
    ]


@dataclass
class BodyTermsConfig:
    """L2D / L3D / Lsmooth settings.

    Attributes:
        sigma: [px] of L2D's Geman-McClure; conf_threshold: keypoints below it do not count.
        near: the nearest depth [m] a point may have to be projected.
        smooth_scale: Lsmooth differentiates through s. With the camera parametrisation the
            world joints carry s c_slam, so Lsmooth then also sees SLAM's frame-to-frame
            jitter times s, which only a smaller s makes smoother; False takes s as a
            constant inside Lsmooth (the person's motion is still smoothed).
        joints3d_outlier: [m] frames whose detected 3D joints jump this far from their
            neighbours' median (and 4x the sequence's typical jump) are dropped from L3D as the
            detector's failures (``coin_warp.fit.outliers``; not in the paper); 0 keeps them.
    """

    sigma: float = 100.0
    conf_threshold: float = 0.3
    near: float = 0.05
    smooth_scale: bool = True
    joints3d_outlier: float = 0.1


@dataclass
class HSRConfig:
    """L_HSR settings and the scene-based initial scale.

    Attributes:
        box_margin: the person's region is the projected joints' box grown by this fraction.
        near: points nearer the camera than this [m] do not count.
        init_scale: take the initial s from the scene (L_HSR's own cue); False: from the feet.
        init_tolerance: the initial s is where the count of violating pairs falls to this
            fraction of its peak (``coin_warp.fit.variables.scene_scale``).
        joints_gradient: L_HSR's gradient reaches the body (the paper's loss); False: the joints
            are constants in it, so it moves the scale, the gauge and the cameras only (its
            nearest-joint proxy cannot bend the body; docs/fit.md).
    """

    box_margin: float = 0.1
    near: float = 0.05
    init_scale: bool = True
    init_tolerance: float = 0.1
    joints_gradient: bool = True


@dataclass
class SDSConfig:
    """The score-distillation term (``coin_warp.prior.sds``).

    Attributes:
        variant: "coin" (Alg. 1: ``ddim_steps`` controlled DDIM steps with soft inpainting) or
            "vanilla" (Eq. 3: one denoiser call from t, no control, no inpainting).
        ddim_steps: denoiser calls from t down to 0 (paper: 10).
        t_min, t_max: t ~ U(t_min, t_max).
        weighting, max_weight: omega(t) and the loss weight's cap (coin_warp.prior.sds.WEIGHTINGS).
        use_control: the control branch (False: the backbone alone, "w/o controlled sampling").
        dynamic_control: c = the current H (False: c = the initial motion, "w/o dynamic control").
        soft_inpainting: blend the observations into x0 (False: "w/o soft inpainting").
        cuda_graphs: on CUDA, replay the denoising loop as a CUDA graph.
        bf16: run the denoiser's matrix products in bfloat16 (torch.autocast); H~0, the loss and
            everything else stay float32. "auto" (the default): on a CUDA card with bf16 units
            (compute capability 8+), where it makes the step 1.4x faster and moves the fit's
            metrics by less than the fit's own spread; not on the CPU, where bf16 has no
            instructions of its own and runs 7x slower; true or false forces it
            (docs/coin-sds.md measures both). ``FitConfig.sds_bf16`` resolves it.
        heading_gradient: the share of the loss's gradient on each window's canonical heading
            that turns the frame it is read from (1, the default: all of it; 0: the heading a
            constant, so a window's first frame keeps its heading error; docs/fit.md, "The
            first frame's heading in COIN-SDS"). The canonical origin is always a constant.
    """

    variant: str = "coin"
    ddim_steps: int = 10
    t_min: float = 0.02
    t_max: float = 0.98
    weighting: str = "1-alpha_bar"
    max_weight: float = 10.0
    use_control: bool = True
    dynamic_control: bool = True
    soft_inpainting: bool = True
    cuda_graphs: bool = True
    bf16: bool | str = "auto"
    heading_gradient: float = 1.0


ANCHOR_MODES = ("held", "always", "never")  # InitConfig.anchor_root


@dataclass
class InitConfig:
    """The starting point: the lifted motion, denoised by the controlled denoiser.

    ``denoise``: the paper's init (Sec. 3.3), with ``sampling`` ("ddim" with ``steps`` steps,
    or "ddpm"); False: the lifted motion as it is. ``ground``: gravity (R0) and s from the floor
    SLAM reconstructed, where it found one (``coin_warp.fit.ground``; not in the paper,
    docs/fit.md); False: R0 from the body's mean up axis, s from L_HSR's bound or the feet.
    ``hold_floor_scale``: an s found from the floor stays fixed through the fit (not in the
    paper; docs/fit.md measures why). ``ground_seconds``: the floor's s from the video's first
    seconds only, before SLAM's rotation drift tilts the cameras (0: from every frame).
    ``depth_from_keypoints``: each frame's camera-space body moved along its viewing ray to
    where it fits the 2D keypoints best, before the lift (``coin_warp.fit.depth``; not in the
    paper, docs/fit.md). ``scale``: the SLAM scale s where it is known (a calibrated rig; or a
    study of the fit under a chosen scale error, ``scripts/stage_study.py --scale-error``): the
    lift uses it instead of an estimate and the fit holds it; the floor still gives gravity.
    ``anchor_root``: the denoised init's root path moved back toward the lifted root, where the
    cameras see the person: the slow part of their difference is added, across each camera's
    image over ``anchor_lateral_seconds`` and along its viewing axis over the longer
    ``anchor_depth_seconds`` (``coin_warp.fit.anchor``; not in the paper, docs/fit.md, "The
    denoised init's root"). "held": where the scale is held (the floor's or ``scale``), since
    the lifted root is only where the person is if the cameras' scale is; "always"; "never".
    """

    ground: bool = True
    hold_floor_scale: bool = True
    ground_seconds: float = GROUND_SECONDS
    depth_from_keypoints: bool = True
    denoise: bool = True
    anchor_root: str = "held"
    anchor_lateral_seconds: float = 0.2
    anchor_depth_seconds: float = 1.0
    sampling: str = "ddim"
    steps: int = 50
    scale: float | None = None


@dataclass
class SamplerConfig:
    """The diffusion baselines of Sec. 4.3 (stages of kind "guided" or "noise", coin_warp.fit.baselines).

    Attributes:
        guidance_scale: guided sampling's gradient step on the clean estimate x0 at each
            denoising step, x0 <- x0 - scale g, g the gradient of the stage's weighted data terms
            with respect to x0 (the prior's normalised features; 0: unguided sampling, the cameras
            still following the gradients). At 1, the first steps move x0 by ~0.05 rms on a
            72-frame synthetic walk, less as the data terms fall.
        ddim_steps: noise optimisation's DDIM steps from the latent noise z_T to the motion.
        noise_lr: z_T's Adam rate (the stage's ``lr`` moves its other groups). Through the
            sampler the motion is sensitive to z_T: on a 72-frame synthetic walk the data terms
            stalled at 0.01 and fell steadily at 0.001.
        noise_init: z_T's start: "inversion" (DDIM inversion of the lifted motion) or "random"
            (Gaussian noise from the fit's seed, the denoised init's start).
    """

    guidance_scale: float = 1.0
    ddim_steps: int = 10
    noise_lr: float = 0.001
    noise_init: str = "inversion"


@dataclass
class FitConfig:
    """Settings of a fit (saved resolved as config.json beside its outputs).

    Attributes:
        method: the preset this tree came from (``coin_warp.fit.methods``); a label only.
        stages: the stages, run in order.
        body, hsr, sds, init: the terms' and the init's settings.
        sampler: the guided-sampling and noise-optimisation baselines' settings (stages of
            kind "guided" / "noise").
        overlap: frames shared by neighbouring windows (paper: 16); the window is the prior's.
        parametrization: "world" (default): the root pose is a free world variable, and the
            image terms hold s, R0, h0 near where the init put them; "camera": the root pose is
            optimised relative to its SLAM camera (scaled by s, placed by R0, h0), so the gauge
            carries the person with the cameras. docs/fit.md compares them: with "camera" the
            one-sided L_HSR has no counterweight and pushes s past the truth where unseen
            points lie in front of the person.
        device: "cpu" or "cuda"; seed: fixes the denoiser's init noise and COIN-SDS's draws.
        checkpoint_every: steps between checkpoints (0: only at the end of each stage).
        sync_every: steps between copies of the losses to the host (progress bar, history, the
            finite check); on a GPU each copy waits for the device.
        min_camera_parallax: s is optimised only when the SLAM camera moves, at the initial
            scale, at least this fraction of its distance to the person (static or panning
            cameras leave s unobservable; it then stays at its initial value).
        compile: how an Adam step's objective runs (forward and backward; the sampling
            baselines stay eager, and a batch of fits knows "graph" only): "auto" (the default: "graph"
            on CUDA, "eager" elsewhere; ``step_mode`` resolves it), "eager" (not compiled),
            "default" (``torch.compile``, inductor), "reduce-overhead" (inductor replaying
            CUDA graphs; CUDA only), "cudagraphs" (the traced forward and backward replayed
            as CUDA graphs of the eager kernels, no code generation; CUDA only), "aot_eager"
            (traced whole by dynamo and AOTAutograd, run by eager kernels: a check that the
            step is one program) or "graph" (no compiler: the whole step, Adam's update
            included, captured as one CUDA graph per stage with torch.cuda.graph and replayed;
            CUDA only; coin_warp.fit.captured). A stage-3 step traces as one graph
            (scripts/graph_breaks.py); docs/fit.md measures them.
    """

    method: str = "coin"
    stages: list[Stage] = field(default_factory=paper_stages)
    body: BodyTermsConfig = field(default_factory=BodyTermsConfig)
    hsr: HSRConfig = field(default_factory=HSRConfig)
    sds: SDSConfig = field(default_factory=SDSConfig)
    init: InitConfig = field(default_factory=InitConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    overlap: int = 16
    parametrization: str = "world"
    device: str = "cpu"
    seed: int = 0
    checkpoint_every: int = 100
    sync_every: int = 25
    min_camera_parallax: float = 0.03
    compile: str = "auto"

    @classmethod
    def paper(
        cls, *, steps=(500, 500, 500), lrs=(0.01, 0.01, 0.001), weights: dict | None = None, **values
    ) -> FitConfig:
        """The paper's three stages with other step counts, rates or weights, plus any field."""
        return cls(stages=paper_stages(steps, lrs, weights), **values)

    def with_steps(self, steps: int) -> FitConfig:
        """The same config with every stage run for ``steps`` steps."""
        return replace(self, stages=[replace(s, steps=int(steps)) for s in self.stages])

    @property
    def total_steps(self) -> int:
        """The number of optimisation steps over all stages."""
        return sum(s.steps for s in self.stages)

    def uses(self, term: str) -> bool:
        """Whether any stage evaluates ``term`` (weight > 0)."""
        return any(term in s.active_terms() for s in self.stages)

    def check(self) -> None:
        """Refuse settings no fit can use, naming the field."""
        if not self.stages:
            raise InputError("stages: expected at least one stage")
        for i, stage in enumerate(self.stages):
            where = f"stages.{i}"
            if not isinstance(stage.steps, int) or stage.steps < 0:
                raise InputError(f"{where}.steps: expected an integer >= 0, got {stage.steps!r}")
            if not float(stage.lr) > 0:
                raise InputError(f"{where}.lr: expected a positive learning rate, got {stage.lr!r}")
            bad = sorted(set(stage.groups) - set(GROUP_NAMES))
            if bad or not stage.groups:
                raise InputError(f"{where}.groups: expected names among {GROUP_NAMES}, got {list(stage.groups)}")
            unknown = sorted(set(stage.terms) - set(TERM_NAMES))
            if unknown:
                raise InputError(f"{where}.terms: unknown terms {unknown} (expected names among {sorted(TERM_NAMES)})")
            negative = {k: w for k, w in stage.terms.items() if not float(w) >= 0}
            if negative:
                raise InputError(f"{where}.terms: expected weights >= 0, got {negative}")
            _check_kind(stage, where)
        if self.overlap < 0:
            raise InputError(f"overlap: expected >= 0 frames, got {self.overlap}")
        if self.parametrization not in ("camera", "world"):
            raise InputError(f"parametrization: expected 'camera' or 'world', got {self.parametrization!r}")
        if not float(self.body.joints3d_outlier) >= 0:
            raise InputError(
                f"body.joints3d_outlier: expected >= 0 metres (0: off), got {self.body.joints3d_outlier!r}"
            )
        if self.sds.variant not in ("coin", "vanilla"):
            raise InputError(f"sds.variant: expected 'coin' or 'vanilla', got {self.sds.variant!r}")
        if self.sds.bf16 not in (True, False, "auto"):
            raise InputError(f"sds.bf16: expected true, false or 'auto', got {self.sds.bf16!r}")
        if not 0.0 <= self.sds.heading_gradient <= 1.0:
            raise InputError(f"sds.heading_gradient: expected a share in [0, 1], got {self.sds.heading_gradient}")
        if self.sds.ddim_steps < 1 or self.init.steps < 1:
            raise InputError(f"sds.ddim_steps, init.steps: expected >= 1, got {self.sds.ddim_steps}, {self.init.steps}")
        if not self.init.ground_seconds >= 0:
            raise InputError(f"init.ground_seconds: expected >= 0 (0: every frame), got {self.init.ground_seconds}")
        if self.init.anchor_root not in ANCHOR_MODES:
            raise InputError(f"init.anchor_root: expected one of {ANCHOR_MODES}, got {self.init.anchor_root!r}")
        for name in ("anchor_lateral_seconds", "anchor_depth_seconds"):
            value = getattr(self.init, name)
            if not (_finite_number(value) and value >= 0):
                raise InputError(f"init.{name}: expected a finite number >= 0 (0: no smoothing), got {value}")
        given = self.init.scale
        if given is not None and not (_finite_number(given) and given > 0):
            raise InputError(f"init.scale: expected a finite SLAM scale > 0 or null (estimated), got {given!r}")
        if self.init.sampling not in ("ddim", "ddpm"):
            raise InputError(f"init.sampling: expected 'ddim' or 'ddpm', got {self.init.sampling!r}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise InputError(f"device: expected 'cpu' or 'cuda', got {self.device!r}")
        if self.sync_every < 1:
            raise InputError(f"sync_every: expected >= 1 step, got {self.sync_every}")
        if self.checkpoint_every < 0:
            raise InputError(f"checkpoint_every: expected >= 0, got {self.checkpoint_every}")
        if not float(self.min_camera_parallax) >= 0:
            raise InputError(
                f"min_camera_parallax: expected >= 0 (a fraction of the distance), got {self.min_camera_parallax}"
            )
        if self.compile not in COMPILE_MODES:
            raise InputError(f"compile: expected one of {COMPILE_MODES}, got {self.compile!r}")
        if self.compile in REPLAYING_MODES and not self._on_cuda:
            raise InputError(
                f"compile: {self.compile!r} replays CUDA graphs; expected device 'cuda', got {self.device!r}"
            )
        if not 0 < self.hsr.init_tolerance < 1:
            raise InputError(f"hsr.init_tolerance: expected a fraction in (0, 1), got {self.hsr.init_tolerance}")
        _check_sampler(self.sampler)

    @property
    def sds_bf16(self) -> bool:
        """Whether COIN-SDS's denoiser runs in bf16: ``sds.bf16``, with "auto" resolved.

        "auto" is bf16 on a CUDA device with bf16 matrix units of its own (compute capability 8
        and up: A100, H100, ...); older cards would only emulate it, slower than float32.
        """
        if self.sds.bf16 != "auto":
            return bool(self.sds.bf16)
        if not self._on_cuda:
            return False
        import torch

        return torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)

    @property
    def step_mode(self) -> str:
        """How a step runs: ``compile``, with "auto" resolved ("graph" on CUDA, else "eager")."""
        if self.compile != "auto":
            return self.compile
        return "graph" if self._on_cuda else "eager"

    @property
    def _on_cuda(self) -> bool:
        """Whether ``device`` names a CUDA device (what the "auto" settings resolve by)."""
        return str(self.device).startswith("cuda")

    def fingerprint(self) -> dict:
        """What must match for a checkpoint to be resumed: everything but six settings.

        The device, the checkpoint and host-copy cadences, the CUDA-graph switch, ``compile`` and
        ``sds.bf16`` change how, not what, is computed (bf16 moves the numbers by rounding, as
        the device does, and "auto" resolves by the device).
        """
        from coin_warp.config import to_data

        data = to_data(self)
        for key in ("device", "checkpoint_every", "sync_every", "compile"):
            data.pop(key)
        data["sds"].pop("cuda_graphs")
        data["sds"].pop("bf16")
        return data


def _check_kind(stage: Stage, where: str) -> None:
    if stage.kind not in STAGE_KINDS:
        raise InputError(f"{where}.kind: expected one of {STAGE_KINDS}, got {stage.kind!r}")
    if stage.kind == "adam":
        return
    if "motion" not in stage.groups:
        raise InputError(
            f"{where}.groups: a {stage.kind!r} stage makes the motion with the prior's sampler; expected 'motion' "
            f"among its groups, got {list(stage.groups)}"
        )
    if float(stage.terms.get("coin_sds", 0.0)) > 0:
        raise InputError(
            f"{where}.terms: coin_sds is not a term of a {stage.kind!r} stage (the prior makes the motion there); "
            f"expected weight 0, got {stage.terms['coin_sds']}"
        )


def _finite_number(x) -> bool:
    """Whether ``x`` is a finite int or float (a bool is not a number here)."""
    return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)


def _check_sampler(sampler: SamplerConfig) -> None:
    scale = sampler.guidance_scale
    if not (_finite_number(scale) and scale >= 0):
        raise InputError(f"sampler.guidance_scale: expected a finite number >= 0, got {scale!r}")
    if isinstance(sampler.ddim_steps, bool) or not isinstance(sampler.ddim_steps, int) or sampler.ddim_steps < 1:
        raise InputError(f"sampler.ddim_steps: expected an integer >= 1, got {sampler.ddim_steps!r}")
    lr = sampler.noise_lr
    if not (_finite_number(lr) and lr > 0):
        raise InputError(f"sampler.noise_lr: expected a finite learning rate > 0, got {lr!r}")
    if sampler.noise_init not in NOISE_INITS:
        raise InputError(f"sampler.noise_init: expected one of {NOISE_INITS}, got {sampler.noise_init!r}")


__all__ = [
    "DEFAULT_WEIGHTS",
    "MOTION_STAGE_WEIGHTS",
    "NOISE_INITS",
    "STAGE_KINDS",
    "SamplerConfig",
    "GROUP_NAMES",
    "TERM_NAMES",
    "BodyTermsConfig",
    "FitConfig",
    "HSRConfig",
    "InitConfig",
    "SDSConfig",
    "Stage",
    "paper_stages",
]
