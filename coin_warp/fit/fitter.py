"""The COIN fitter: stages of Adam over the world motion, shape, gauge and cameras.

    min_{H, C, s, h0, R0, beta}  L2D + L3D + Lbeta + Lsmooth + Lcontact + L_COIN-SDS + L_HSR

The stages are data (``FitConfig.stages``; the paper's three by default, appendix C):

    1. R0, h0, s, beta               (lr 0.01)
    2. + the global motion H         (lr 0.01), + COIN-SDS
    3. + the full camera trajectory  (lr 0.001), + camera smoothness and anchor

A fit is the sequence of its steps:

    run = prepare(observations, config, body, prior)      windows, draws, lifted variables
    progress = resume(run, out_dir) or initialise(run)    where to start, the init snapshot
    for each stage from there: run_stage(run, ...)        Adam over the stage's groups
    result(run, progress)                                 world motion, cameras, history

Usage:
    result = fit(Observations.load("obs.npz"), FitConfig(), out_dir="run")
    result.save("run/result.npz")
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm.auto import tqdm

from coin_warp.atomic import atomic_path
from coin_warp.config import write_resolved
from coin_warp.fit import checkpoint as ckpt
from coin_warp.fit import init as fit_init
from coin_warp.fit import provenance as prov
from coin_warp.fit.anchor import anchored_translation
from coin_warp.fit.compiled import compiled_objective
from coin_warp.fit.config import DEFAULT_WEIGHTS, FitConfig, Stage
from coin_warp.fit.objective import Objective
from coin_warp.fit.variables import GROUPS, FitVariables
from coin_warp.fit.windows import WindowPlan, plan_windows
from coin_warp.motion.representation import MotionParams
from coin_warp.phases import phase  # named ranges for profilers and bench fit's timers (free when off)
from coin_warp.validate import InputError

if TYPE_CHECKING:
    from coin_warp.data.observations import Observations

log = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
PRIOR_FPS = 30.0  # the frame rate the priors are trained at (coin_warp.prior.train), unless their info says
# The fewest frames a fit takes: the body terms (kernels/body_losses.py) take accelerations,
# second differences over frames, which 1 or 2 frames do not have; nor do they show a motion.
MIN_FRAMES = 3


@dataclass
class FitResult:
    """A fit's output (T frames).

    Attributes:
        global_orient (T, 3), body_pose (T, 23, 3), transl (T, 3), contacts (T, 4), betas (10,):
            world SMPL motion [rad, m]; joints (T, 24, 3) its world joints [m].
        cam_to_world: (T, 4, 4) world cameras.
        scale: SLAM-to-metric s; R0 (3, 3); h0 [m].
        history: stage name -> list of per-step {term: weighted value, "total": sum}.
        init: the same arrays (joints, cam_to_world, scale) at the start of the first stage.
    """

    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    contacts: np.ndarray
    betas: np.ndarray
    joints: np.ndarray
    cam_to_world: np.ndarray
    scale: float
    R0: np.ndarray
    h0: float
    history: dict
    init: dict

    def save(self, path) -> None:
        """Write the result to the .npz file ``path`` (history as JSON, init fields prefixed ``init_``)."""
        arrays = {k: np.asarray(v) for k, v in dataclasses.asdict(self).items() if k not in ("history", "init")}
        arrays.update({f"init_{k}": np.asarray(v) for k, v in self.init.items()})
        arrays["history"] = np.asarray(json.dumps(self.history))
        with atomic_path(path) as tmp:
            np.savez(tmp, **arrays)

    @classmethod
    def load(cls, path) -> FitResult:
        """The result that ``save`` wrote to ``path``."""
        with np.load(path, allow_pickle=False) as data:
            values = {k: data[k] for k in data.files}
        init = {k[len("init_") :]: values.pop(k) for k in list(values) if k.startswith("init_")}
        init["scale"] = float(init["scale"])
        history = json.loads(str(values.pop("history")))
        values["scale"], values["h0"] = float(values["scale"]), float(values["h0"])
        return cls(**values, history=history, init=init)


@dataclass
class FitProgress:
    """Handed to ``fit``'s callback after every step: stage index, step within it, losses."""

    stage: int
    step: int
    losses: dict


@dataclass
class Run:
    """What a fit works on, built once: the observations, models, windows, draws and variables."""

    observations: Observations
    config: FitConfig
    body: object
    prior: object
    plan: WindowPlan
    generator: torch.Generator
    variables: FitVariables
    record: dict  # provenance (coin_warp.fit.provenance)
    out_dir: str | None
    lifted: object  # MotionParams: the lifted world motion, before any step or denoising
    objective: Objective | None = None
    compiled: object | None = None  # CompiledObjective of ``objective`` (FitConfig.compile), or None: eager
    latents: dict = field(default_factory=dict)  # the diffusion baselines' latents (fit.baselines), checkpointed


@dataclass
class Progress:
    """Where a fit stands: the next stage and step, the history, the init snapshot and Adam's state.

    Also whether s is held fixed (decided once, at the initial scale).
    """

    stage: int
    step: int
    history: dict
    init: dict
    scale_fixed: bool
    optimizer_tensors: dict = field(default_factory=dict)


def fit(
    observations,
    config: FitConfig | None = None,
    *,
    out_dir=None,
    resume: bool = False,
    progress: bool = True,
    prior=None,
    body=None,
    callback: Callable[[FitProgress], None] | None = None,
    observations_path=None,
    prior_path=None,
) -> FitResult:
    """Fit the world motion and cameras of ``observations`` (an Observations).

    Args:
        config: FitConfig (None: the defaults).
        out_dir: folder for checkpoints and config.json (None: no checkpoints).
        resume: continue from the checkpoint in ``out_dir`` (a fresh start when there is none);
            a checkpoint of another run (observations, config, prior, code version) is refused.
        prior: a MotionPrior with a control branch (None: the shipped prior).
        body: the BodyModel (None: the built-in body).
        callback: called with a FitProgress after every step (raise from it to stop a fit).
        observations_path, prior_path: recorded in config.json's provenance.
    """
    config = _checked(observations, config or FitConfig(), out_dir, resume)
    body, prior = _models(config, body, prior, fps=observations.fps)
    run = prepare(observations, config, body, prior, out_dir, observations_path, prior_path)
    state = resume_from_checkpoint(run) if resume else None
    if state is None:
        state = initialise(run)
    _write_config(run)
    run.objective = build_objective(run)
    run.compiled = compiled_objective(run.objective, run.config.step_mode)
    bar = tqdm(total=config.total_steps, desc="fit", unit="step", disable=not progress)
    bar.update(sum(s.steps for s in config.stages[: state.stage]) + state.step)
    try:
        for index in range(state.stage, len(config.stages)):
            with phase("stage"):
                run_stage(run, index, state, bar, callback)
    finally:
        bar.close()
    return result(run, state)


def _checked(observations, config: FitConfig, out_dir, resume: bool) -> FitConfig:
    from coin_warp.data.observations import Observations

    if not isinstance(observations, Observations):
        raise InputError(f"observations: expected an Observations, got {type(observations).__name__}")
    if observations.num_frames < MIN_FRAMES:
        raise InputError(
            f"observations: expected at least {MIN_FRAMES} frames to fit (the motion's accelerations need 3), got "
            f"{observations.num_frames}"
        )
    if not isinstance(config, FitConfig):
        raise InputError(f"config: expected a FitConfig, got {type(config).__name__}")
    config.check()
    if resume and out_dir is None:
        raise InputError("resume: needs out_dir, the folder holding the checkpoint")
    return config


def _models(config: FitConfig, body, prior, fps: float | None = None):
    """The body and prior on the fit's device (loaded when not given), checked."""
    device = config.device
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model(device=device)
    if prior is None:
        from coin_warp.prior import load_default_prior

        prior = load_default_prior(device=device)
    if config.uses("coin_sds") and config.sds.use_control and not prior.has_control:
        raise InputError("prior: COIN-SDS with control needs a prior with a control branch; this one has none")
    if config.init.denoise and not prior.has_control:
        raise InputError("prior: the denoised init needs a prior with a control branch; this one has none")
    sampled = sorted({s.kind for s in config.stages if s.kind != "adam"})
    if sampled and not prior.has_control:
        raise InputError(f"prior: {sampled} stages sample with the control branch; this prior has none")
    wanted = torch.device(device)
    for name, where in (("body", body.v_template.device), ("prior", prior.device)):
        if where.type != wanted.type or (wanted.index is not None and where != wanted):
            raise InputError(
                f"{name}: expected it on the fit's device {device!r}, got one on {where} (load it with "
                f"device={device!r})"
            )
    prior_fps = float((prior.info or {}).get("fps", PRIOR_FPS)) if hasattr(prior, "info") else PRIOR_FPS
    if fps is not None and abs(float(fps) - prior_fps) > 0.01 * prior_fps:
        # The prior's windows, Lsmooth's accelerations and the contact speeds are all per frame:
        # fitted as they are, the frames are taken as the prior's. Warned, not refused, so that a
        # bundle with a mislabelled rate still fits; resample it for a faithful prior.
        warnings.warn(
            f"fps: the observations are at {float(fps):g} fps, the prior was trained at {prior_fps:g} fps; "
            f"their frames are fitted as {prior_fps:g} fps frames (resample them to {prior_fps:g} fps to avoid this)",
            stacklevel=3,
        )
        log.warning("observations at %g fps fitted as %g fps frames (the prior's rate)", float(fps), prior_fps)
    if config.overlap >= prior.window:
        raise InputError(
            f"overlap: expected fewer than the prior's window ({prior.window}) frames, got {config.overlap}"
        )
    return body, prior


def prepare(observations, config: FitConfig, body, prior, out_dir=None, observations_path=None, prior_path=None) -> Run:
    """The windows, the random draws and the lifted variables of a fit."""
    from coin_warp.fit.memory import check_fit_memory, prior_sizes

    num_points = len(observations.scene_points) if observations.has_scene else 0
    check_fit_memory(
        observations.num_frames, config.device, num_points=num_points, overlap=config.overlap, **prior_sizes(prior)
    )
    plan = plan_windows(observations.num_frames, prior.window, config.overlap)
    if plan.padded:
        log.info("%d frames: one window of %d, padded (the padded slots carry no weight)", plan.num_frames, plan.length)
    variables = fit_init.lift(
        observations, body, device=config.device, use_scene=config.hsr.init_scale and config.uses("hsr"),
        parametrization=config.parametrization, scene_tolerance=config.hsr.init_tolerance,
        use_ground=config.init.ground, check_scene=config.uses("hsr_front"),
        ground_seconds=config.init.ground_seconds, depth_from_keypoints=config.init.depth_from_keypoints,
        scale=config.init.scale,
    )  # fmt: skip
    record = prov.provenance(observations, prior, observations_path=observations_path, prior_path=prior_path)
    generator = fit_generator(config.device, config.seed)
    with torch.no_grad():  # a copy: in the "world" parametrisation motion() hands out the variables themselves
        lifted = variables.motion()
        lifted = type(lifted)(*(x.clone() for x in (lifted.global_orient, lifted.body_pose, lifted.transl,
                                                     lifted.contacts)))  # fmt: skip
    return Run(observations, config, body, prior, plan, generator, variables, record, _folder(out_dir), lifted)


def fit_generator(device, seed: int) -> torch.Generator:
    """The fit's random draws (COIN-SDS's t and noise, the samplers' noise), made on the fit's device.

    On a GPU a step then draws without host work or a copy (what a captured step needs); the
    CPU's and a GPU's streams of numbers differ for the same seed.
    """
    return torch.Generator(device=torch.device(device)).manual_seed(int(seed))


def restore_generator(generator: torch.Generator, saved: torch.Tensor, seed: int, state: dict) -> None:
    """Put a checkpoint's generator state back; one saved on another kind of device reseeds instead.

    A CPU generator's state and a GPU's differ in kind and size, so a run moved between them
    cannot continue its stream: it goes on with draws seeded from the seed and the step reached.
    """
    saved = saved.detach().to("cpu", torch.uint8)
    if saved.numel() == generator.get_state().numel():
        generator.set_state(saved)
        return
    moved = int(seed) + 1_000_003 * (int(state["stage"]) + 1) + int(state["step"])
    log.warning(
        "resume: the checkpoint's random draws were made on another kind of device; going on with draws "
        "seeded from the seed and the step reached (stage %d, step %d)", state["stage"], state["step"],
    )  # fmt: skip
    generator.manual_seed(moved)


def _folder(out_dir) -> str | None:
    if out_dir is None:
        return None
    out_dir = os.fspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"out_dir: {out_dir} is a file; expected a folder for the fit's outputs")
    return out_dir


# The initial scales that are only a rough start (``fit.init.lift``'s sources without a floor)
_ROUGH_SCALES = {
    "scene": "L_HSR's bound (the smallest s at which hidden scene points lie behind the person)",
    "feet": "the stance feet (the s at which the lifted feet are stillest)",
}


def initialise(run: Run) -> Progress:
    """A fresh start: the optional denoised init, the init snapshot, the scale decision."""
    config, v = run.config, run.variables
    given = config.init.scale is not None
    held = given or (config.init.hold_floor_scale and v.scale_source == "ground")
    if config.init.denoise:
        _, mask = fit_init.evidence(run.observations, run.plan, device=config.device)
        lifted = v.motion()
        denoised = fit_init.denoise(
            run.prior, run.plan, lifted, mask, method=config.init.sampling, steps=config.init.steps,
            generator=run.generator,
        )  # fmt: skip
        # the lifted root is only where the person is if the cameras' scale is: anchor to it
        # where the scale is held (the floor's or a given one), not to a first estimate
        if config.init.anchor_root == "always" or (config.init.anchor_root == "held" and held):
            R_w2c, _ = v.world_to_camera()
            valid = torch.as_tensor(np.asarray(run.observations.valid), device=R_w2c.device)
            transl = anchored_translation(
                denoised.transl.to(R_w2c), lifted.transl.to(R_w2c), R_w2c, valid, float(run.observations.fps),
                config.init.anchor_lateral_seconds, config.init.anchor_depth_seconds,
            )  # fmt: skip
            denoised = MotionParams(denoised.global_orient, denoised.body_pose, transl, denoised.contacts)
        v.set_motion(denoised)
    parallax = camera_parallax(v, run.observations)
    fixed = parallax < config.min_camera_parallax
    if held:
        why = "the one given (init.scale)" if given else "the floor's (init.hold_floor_scale)"
        log.info("the scale stays at %.4g, %s", float(v.scale().detach()), why)
    elif fixed:
        log.info(
            "the SLAM camera moves %.1f %% of its distance to the person (< %.1f %%): the scale is unobservable "
            "and stays at %.3f",
            100 * parallax,
            100 * config.min_camera_parallax,
            float(v.scale().detach()),
        )
    elif v.scale_source in _ROUGH_SCALES:
        # without a floor the scale starts from a one-sided cue, and the image terms hold the
        # person where the init put it, so the fit moves s little: the user should know
        warnings.warn(
            f"init.scale: no floor was found in the scene points (or there are none), so the SLAM scale starts at "
            f"{float(v.scale().detach()):.4g} from {_ROUGH_SCALES[v.scale_source]}, which erred by 8 % in the "
            "median, mostly low, and by up to half on our own moving-camera sequences (docs/fit.md); give "
            "init.scale if it is known",
            stacklevel=2,
        )
        log.warning("the SLAM scale starts from %s: no floor found", v.scale_source)
    history = {stage.name: [] for stage in config.stages}
    return Progress(0, 0, history, _snapshot(v, run.body), scale_fixed=bool(fixed or held))


def resume_from_checkpoint(run: Run) -> Progress | None:
    """The saved progress of this same run, or None when ``out_dir`` holds no checkpoint."""
    saved = ckpt.load_checkpoint(run.out_dir, run.config.device)
    if saved is None:
        log.warning("resume: no checkpoint in %s, starting afresh", run.out_dir)
        return None
    tensors, state = saved
    prov.check_same_run(state.get("identity"), _identity(run), run.out_dir)
    run.variables.load_state({k[len("var.") :]: v for k, v in tensors.items() if k.startswith("var.")})
    restore_generator(run.generator, tensors["rng"], run.config.seed, state)
    run.latents = {k[len("latent.") :]: v for k, v in tensors.items() if k.startswith("latent.")}
    init = {k: np.asarray(v) for k, v in state["init"].items()}
    init["scale"] = float(init["scale"])
    return Progress(state["stage"], state["step"], state["history"], init, bool(state["scale_fixed"]), tensors)


def _identity(run: Run) -> dict:
    return prov.identity(run.config.fingerprint(), run.record)


def _write_config(run: Run) -> None:
    if run.out_dir is None:
        return
    os.makedirs(run.out_dir, exist_ok=True)
    write_resolved(run.config, os.path.join(run.out_dir, CONFIG_FILE), provenance=run.record)


def build_objective(run: Run) -> Objective:
    """The fit's Objective over ``run``'s observations and variables, with COIN-SDS as configured."""
    return Objective(
        run.observations, run.config, run.variables, run.body, run.prior, run.plan, run.generator,
        sds=_sds(run.config, run.prior), initial_motion=run.lifted,
    )  # fmt: skip


def _sds(config: FitConfig, prior):
    """The configured score distillation (None when no stage weighs COIN-SDS)."""
    if not config.uses("coin_sds"):
        return None
    from coin_warp.prior.sds import CoinSDS

    s = config.sds
    if s.variant == "vanilla":  # Eq. 3: one denoiser call from t to x0, no control, no inpainting
        return CoinSDS(prior, ddim_steps=1, t_min=s.t_min, t_max=s.t_max, use_control=False, soft_inpainting=False,
                       weighting=s.weighting, max_weight=s.max_weight, cuda_graphs=s.cuda_graphs,
                       bf16=config.sds_bf16, heading_gradient=s.heading_gradient)  # fmt: skip
    return CoinSDS(
        prior, ddim_steps=s.ddim_steps, t_min=s.t_min, t_max=s.t_max, use_control=s.use_control,
        soft_inpainting=s.soft_inpainting, weighting=s.weighting, max_weight=s.max_weight, cuda_graphs=s.cuda_graphs,
        bf16=config.sds_bf16, heading_gradient=s.heading_gradient,
    )  # fmt: skip


def run_stage(run: Run, index: int, state: Progress, bar, callback) -> None:
    """Adam over the stage's groups for its steps, checkpointing on the way and at its end.

    A stage of kind "guided" or "noise" makes the motion with the prior's sampler instead
    (coin_warp.fit.baselines); its other groups take the Adam steps.
    """
    loop = StageLoop(run, index, state, bar, callback)
    for step in loop.remaining():
        with phase("step"):
            losses = loop.take_step(step)
        loop.done(step, losses)
    loop.finish()


class StageLoop:
    """One stage of one fit, a step at a time: its optimiser, its records and its checkpoints.

    ``run_stage`` drives one fit through it; a batch of fits (coin_warp.fit.batch) drives
    several in lockstep, taking their steps together and handing each its own losses.
    """

    def __init__(self, run: Run, index: int, state: Progress, bar, callback) -> None:
        config, v = run.config, run.variables
        self.run, self.index, self.state, self.bar, self.callback = run, index, state, bar, callback
        self.stage = stage = config.stages[index]
        fixed = {id(v.params["log_scale"])} if state.scale_fixed else set()
        params = [p for group in stage.groups for p in v.group(group) if id(p) not in fixed]
        self.first = state.step if index == state.stage else 0
        self.sampler = None
        if stage.kind != "adam":
            from coin_warp.fit.baselines import sampler_stage

            self.sampler = sampler_stage(run, stage, index, resume=self.first > 0)
            params = self.sampler.parameters(params)
        # a captured step (compile "graph") updates inside the graph: Adam keeps its step counts on the device
        capturable = config.step_mode == "graph"
        self.optimizer = torch.optim.Adam(params, lr=float(stage.lr), capturable=capturable) if params else None
        if self.first > 0 and self.optimizer is not None:
            ckpt.restore_optimizer(self.optimizer, state.optimizer_tensors)
        self.record = state.history.setdefault(stage.name, [])
        # The losses stay on the device and come to the host every sync_every steps (one copy for
        # all of them): the progress bar, the history and the finite check are updated then. A
        # checkpoint is only written after its steps were found finite; a callback sees each step.
        self.every = 1 if callback is not None else max(1, config.sync_every)
        self.pending: list[tuple[int, dict[str, torch.Tensor]]] = []
        self.captured = None  # CapturedStep (compile "graph"), made at the first step taken alone

    def remaining(self) -> range:
        """The steps of this stage still to take."""
        return range(self.first, self.stage.steps)

    def take_step(self, step: int) -> dict[str, torch.Tensor]:
        """One whole step of this fit alone (an Adam step, or the sampler's); its weighted terms, detached."""
        if self.sampler is not None:
            return self.sampler.step(step, self.optimizer)
        if self.run.config.step_mode == "graph" and self.optimizer is not None:
            if self.captured is None:
                from coin_warp.fit.captured import CapturedStep

                # "auto" chose the graph: a step that cannot be captured falls back to eager steps
                strict = self.run.config.compile == "graph"
                self.captured = CapturedStep(self.run, self.stage, self.optimizer, strict=strict)
            return self.captured()
        return optimisation_step(self.run, self.stage, self.optimizer)

    def done(self, step: int, losses: dict[str, torch.Tensor]) -> None:
        """After step ``step``: keep its losses; flush and checkpoint when due."""
        self.pending.append((step, losses))
        every = self.run.config.checkpoint_every
        checkpoint = every and (step + 1) % every == 0 and step + 1 < self.stage.steps
        if checkpoint or len(self.pending) >= self.every:
            self.flush()
        if checkpoint:
            save(self.run, self.state, self.index, step + 1, self.optimizer)

    def flush(self) -> None:
        """The pending steps' losses to the host: history, progress bar, callback, finite check."""
        if not self.pending:
            return
        entries = _records(self.pending, self.stage)
        self.record.extend(entries)
        self.bar.update(len(entries))
        self.bar.set_postfix_str(f"{self.stage.name} loss {entries[-1]['total']:.4g}")
        if self.callback is not None:
            for (step, _), entry in zip(self.pending, entries, strict=True):
                self.callback(FitProgress(self.index, step, entry))
        self.pending.clear()

    def finish(self) -> None:
        """The stage is done: the last losses flushed, the next stage's start checkpointed."""
        self.flush()
        if self.sampler is not None:
            self.sampler.finish()
        self.state.stage, self.state.step = self.index + 1, 0
        save(self.run, self.state, self.index + 1, 0, None)  # the next stage starts with a fresh Adam


def optimisation_step(run: Run, stage: Stage, optimizer) -> dict[str, torch.Tensor]:
    """One Adam step on the stage's objective; returns its weighted terms (detached)."""
    if optimizer is not None:
        optimizer.zero_grad(set_to_none=True)
    losses = run.objective(stage) if run.compiled is None else run.compiled(stage)
    if losses and optimizer is not None:
        total = sum(losses.values())
        if total.requires_grad:
            with phase("backward"):
                total.backward()
            with phase("optimizer"):
                optimizer.step()
    if run.compiled is not None and run.compiled.keeps_outputs:
        return {k: t.detach().clone() for k, t in losses.items()}
    return {k: t.detach() for k, t in losses.items()}


def _records(pending: list[tuple[int, dict[str, torch.Tensor]]], stage: Stage) -> list[dict]:
    """The steps' weighted terms and totals as floats (one host copy); a non-finite one stops the fit."""
    names = list(pending[0][1])
    if not names:
        return [{"total": 0.0} for _ in pending]
    values = torch.stack([torch.stack([losses[n] for n in names]) for _, losses in pending]).tolist()
    entries = []
    for (step, _), row in zip(pending, values, strict=True):
        entry = dict(zip(names, row, strict=True))
        entry["total"] = float(sum(row))
        bad = [k for k in names if not np.isfinite(entry[k])]
        if bad or not np.isfinite(entry["total"]):
            terms = ", ".join(f"{k} = {entry[k]}" for k in bad)
            raise FloatingPointError(f"{stage.name} step {step}: the loss became non-finite ({terms or 'total'}); "
                                     "the last checkpoint is kept")  # fmt: skip
        entries.append(entry)
    return entries


def save(run: Run, state: Progress, stage: int, step: int, optimizer) -> None:
    """A checkpoint of the variables, the draws, Adam's state and the progress (with the run's identity)."""
    if run.out_dir is None:
        return
    tensors = {f"var.{k}": t for k, t in run.variables.state().items()}
    tensors["rng"] = run.generator.get_state()
    tensors.update({f"latent.{k}": t.detach() for k, t in run.latents.items()})
    if optimizer is not None:
        tensors.update(ckpt.optimizer_tensors(optimizer))
    init = {k: np.asarray(t) if np.ndim(t) else float(t) for k, t in state.init.items()}
    ckpt.save_checkpoint(run.out_dir, tensors, {
        "stage": stage, "step": step, "num_frames": run.observations.num_frames, "history": state.history,
        "init": init, "scale_fixed": state.scale_fixed, "identity": _identity(run),
    })  # fmt: skip


@torch.no_grad()
def _snapshot(variables: FitVariables, body) -> dict:
    T = variables.num_frames
    motion = variables.motion()
    joints = body.joints(
        variables.betas[None].expand(T, -1), motion.global_orient, motion.body_pose.reshape(T, 69), motion.transl
    )
    return {
        "joints": joints.cpu().numpy(),
        "cam_to_world": variables.cam_to_world_matrices().cpu().numpy(),
        "scale": float(variables.scale()),
    }


@torch.no_grad()
def result(run: Run, state: Progress) -> FitResult:
    """The fit's world motion, cameras and gauge, with its history and init snapshot."""
    v = run.variables
    motion = v.motion()
    snap = _snapshot(v, run.body)

    def to_np(t):
        return t.detach().cpu().numpy()

    return FitResult(
        global_orient=to_np(motion.global_orient), body_pose=to_np(motion.body_pose), transl=to_np(motion.transl),
        contacts=to_np(motion.contacts), betas=to_np(v.betas), joints=snap["joints"],
        cam_to_world=snap["cam_to_world"], scale=snap["scale"], R0=to_np(v.R0()), h0=float(v.h0),
        history=state.history, init=state.init,
    )  # fmt: skip


def camera_parallax(variables: FitVariables, observations: Observations) -> float:
    """How far the SLAM camera moves relative to the person's distance from it.

    The farthest the camera gets from its first position, at the current scale, over the median
    distance of the person (the camera-space estimate's root) from the camera.
    """
    c = variables.slam.c.detach()
    baseline = float((c - c[0]).norm(dim=-1).max() * variables.scale().detach())
    valid = np.asarray(observations.valid, dtype=bool)
    depth = np.linalg.norm(np.asarray(observations.smpl_transl)[valid], axis=-1)
    return baseline / max(float(np.median(depth)) if depth.size else 1.0, 1e-6)


__all__ = ["DEFAULT_WEIGHTS", "FitConfig", "FitProgress", "FitResult", "GROUPS", "fit"]
