"""The COIN fitter: three stages of Adam over the world motion, shape, gauge and cameras.

    min_{H, C, s, h0, R0, beta}  L2D + L3D + Lbeta + Lsmooth + Lcontact + L_COIN-SDS + L_HSR

Stages (paper appendix C, after PACE):
    1. R0, h0, s, beta               (lr 0.01)
    2. + the global motion H         (lr 0.01)
    3. + the full camera trajectory  (lr 0.001), with camera smoothness
COIN-SDS runs on windows of the prior's length (128) overlapping by 16 frames, all windows
in one batch; it has no gradient on stage 1's variables, so stage 1 skips it.

Usage:
    result = fit(Observations.load("obs.npz"), FitConfig(), out_dir="run")
    result.save("run/result.npz")
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from coin_warp.atomic import atomic_path
from coin_warp.body import keypoints as kp
from coin_warp.fit import checkpoint as ckpt
from coin_warp.fit import init as fit_init
from coin_warp.fit.coin_sds import CoinSDS, CoinSDSTerm
from coin_warp.fit.terms import BODY_TERMS, BetaTerm, BodyTerms, CameraSmoothnessTerm, HSRTerm, LossInputs
from coin_warp.fit.variables import GROUPS, FitVariables
from coin_warp.fit.windows import plan_windows
from coin_warp.geometry.rigid import invert_rigid
from coin_warp.validate import InputError

if TYPE_CHECKING:
    from coin_warp.data.observations import Observations

log = logging.getLogger(__name__)

STAGE_GROUPS = (("gauge", "shape"), ("gauge", "shape", "motion"), ("gauge", "shape", "motion", "cameras"))
# Default weights (the paper gives none). Chosen so that at a typical init each weighted term
# is O(0.1..1): L2D sums a Geman-McClure (sigma 100 px) over keypoints, ~1e3 per frame at
# ~10 px errors; L3D and Lcontact are squared metres per frame; Lsmooth squared joint
# accelerations [m/frame^2]^2; COIN-SDS is a mean over normalised features.
DEFAULT_WEIGHTS = {
    "2d": 1e-3, "3d": 10.0, "contact": 100.0, "smooth": 10.0, "beta": 1e-2, "coin_sds": 1.0, "hsr": 1.0,
    "camera_smooth": 100.0, "camera_anchor": 100.0,
}  # fmt: skip


@dataclass
class FitConfig:
    """Settings of a fit (saved as config.json next to its outputs).

    Attributes:
        steps: Adam steps of stages 1, 2, 3 (paper: 500 each).
        lrs: their learning rates (paper: 0.01, 0.01, 0.001).
        weights: term name -> weight (DEFAULT_WEIGHTS' names; 0 drops a term).
        overlap: frames shared by neighbouring windows (paper: 16); the window length is the prior's.
        ddim_steps: COIN-SDS's DDIM steps per evaluation (paper: 10); it runs every step of stages 2-3.
        init_denoise: initialise H with the controlled denoiser (the paper's init) instead of the
            lifted motion. Off by default: with the shipped prior the denoised motion loses the
            2D alignment (L2D x20 on a synthetic walk, docs/fit.md), the prior's root following
            its control least well.
        init_sampling, init_steps: how: "ddim" with ``init_steps`` steps, or "ddpm" (every step).
        device: "cpu" or "cuda".
        seed: fixes the denoiser's init noise and COIN-SDS's draws.
        checkpoint_every: steps between checkpoints (0: only at the end of each stage).
        min_camera_parallax: the scale s is optimised only when the SLAM camera moves, at the
            initial scale, at least this fraction of its distance to the person: a camera that
            only rotates (static, panning; SLAM's jitter aside) leaves s unobservable, and
            L_HSR, one-sided, would then only ever push it up; it stays at its scene-based
            initial value.
        cuda_graphs: on CUDA, replay COIN-SDS's denoising loop as a CUDA graph (the same math,
            without its ~2000 launches from the host each step); False runs it eagerly (for
            timing against it, or to debug the loop). No effect on the CPU.
    """

    steps: tuple[int, int, int] = (500, 500, 500)
    lrs: tuple[float, float, float] = (0.01, 0.01, 0.001)
    weights: dict = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    overlap: int = 16
    ddim_steps: int = 10
    init_denoise: bool = False
    init_sampling: str = "ddim"
    init_steps: int = 50
    device: str = "cpu"
    seed: int = 0
    checkpoint_every: int = 100
    min_camera_parallax: float = 0.03
    cuda_graphs: bool = True

    def check(self) -> None:
        steps, lrs = tuple(self.steps), tuple(self.lrs)
        if len(steps) != 3 or any(not isinstance(s, (int, np.integer)) or s < 0 for s in steps):
            raise InputError(f"steps: expected 3 non-negative integers (one per stage), got {self.steps!r}")
        if len(lrs) != 3 or any(not (float(lr) > 0) for lr in lrs):
            raise InputError(f"lrs: expected 3 positive learning rates, got {self.lrs!r}")
        unknown = sorted(set(self.weights) - set(DEFAULT_WEIGHTS))
        if unknown:
            raise InputError(f"weights: unknown terms {unknown} (expected names among {sorted(DEFAULT_WEIGHTS)})")
        if any(not (float(w) >= 0) for w in self.weights.values()):
            raise InputError(f"weights: expected non-negative weights, got {self.weights}")
        if self.overlap < 0:
            raise InputError(f"overlap: expected >= 0 frames, got {self.overlap}")
        if self.ddim_steps < 1 or self.init_steps < 1:
            raise InputError(f"ddim_steps, init_steps: expected >= 1, got {self.ddim_steps}, {self.init_steps}")
        if self.init_sampling not in ("ddim", "ddpm"):
            raise InputError(f"init_sampling: expected 'ddim' or 'ddpm', got {self.init_sampling!r}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise InputError(f"device: expected 'cpu' or 'cuda', got {self.device!r}")
        if self.checkpoint_every < 0:
            raise InputError(f"checkpoint_every: expected >= 0, got {self.checkpoint_every}")
        if not (float(self.min_camera_parallax) >= 0):
            raise InputError(f"min_camera_parallax: expected >= 0 (a fraction of the distance to the person), got {self.min_camera_parallax}")

    def weight(self, name: str) -> float:
        return float(self.weights.get(name, DEFAULT_WEIGHTS[name]))

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "steps": list(self.steps), "lrs": list(self.lrs)}


@dataclass
class FitResult:
    """A fit's output (T frames).

    Attributes:
        global_orient (T, 3), body_pose (T, 23, 3), transl (T, 3), contacts (T, 4), betas (10,):
            world SMPL motion [rad, m]; joints (T, 24, 3) its world joints [m].
        cam_to_world: (T, 4, 4) world cameras.
        scale: SLAM-to-metric s; R0 (3, 3); h0 [m].
        history: stage name -> list of per-step {term: weighted value, "total": sum}.
        init: the same arrays (joints, cam_to_world, scale) at the start of stage 1.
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
        arrays = {k: np.asarray(v) for k, v in dataclasses.asdict(self).items() if k not in ("history", "init")}
        arrays.update({f"init_{k}": np.asarray(v) for k, v in self.init.items()})
        arrays["history"] = np.asarray(json.dumps(self.history))
        with atomic_path(path) as tmp:
            np.savez(tmp, **arrays)

    @classmethod
    def load(cls, path) -> "FitResult":
        with np.load(path, allow_pickle=False) as data:
            values = {k: data[k] for k in data.files}
        init = {k[len("init_") :]: values.pop(k) for k in list(values) if k.startswith("init_")}
        init["scale"] = float(init["scale"])
        history = json.loads(str(values.pop("history")))
        values["scale"], values["h0"] = float(values["scale"]), float(values["h0"])
        return cls(**values, history=history, init=init)


@dataclass
class FitProgress:
    """Handed to ``fit``'s callback after every step: stage (0-2), step within it, losses."""

    stage: int
    step: int
    losses: dict


class Objective:
    """The loss of one step: builds LossInputs from the variables and sums the stage's terms."""

    def __init__(self, obs, config: FitConfig, variables: FitVariables, body, prior, plan, generator) -> None:
        dev = config.device
        as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
        self.config, self.variables, self.body, self.prior, self.plan = config, variables, body, prior, plan
        valid = as_t(obs.valid)
        self.K = as_t(obs.intrinsics)
        self.keypoints2d = as_t(obs.keypoints_2d)
        self.keypoints_conf = as_t(obs.keypoints_2d_conf) * valid[:, None]  # invalid frames do not count
        self.joints3d = as_t(obs.joints_3d)
        self.joints3d_conf = as_t(obs.joints_3d_conf) * valid[:, None]
        self.boxes = as_t(obs.boxes) if obs.boxes is not None else None
        self.keypoint_map = kp.KeypointMap(obs.keypoints_2d_format, body)
        self.face = None
        if self.keypoint_map.vertex_ids is not None:
            self.face = body.vertex_subset(torch.as_tensor(self.keypoint_map.vertex_ids, device=dev))
        weights = {name: config.weight(name) for name in BODY_TERMS}
        self.body_terms = BodyTerms(weights=weights)
        self.beta_term = BetaTerm(weight=config.weight("beta"))
        self.camera_term = CameraSmoothnessTerm(weight=config.weight("camera_smooth"))
        self.hsr = None
        if obs.has_scene and config.weight("hsr") > 0 and len(obs.scene_points):
            self.hsr = HSRTerm(weight=config.weight("hsr"), image_size=tuple(float(v) for v in obs.image_size))
            self.points = as_t(obs.scene_points)
            self.seen = torch.as_tensor(obs.visibility_dense(), device=dev)
        self.sds = None
        if config.weight("coin_sds") > 0:
            confidence, mask = fit_init.evidence(obs, plan, device=dev)
            self.sds = CoinSDSTerm(
                weight=config.weight("coin_sds"), sds=CoinSDS(prior, ddim_steps=config.ddim_steps, cuda_graphs=config.cuda_graphs),
                confidence=confidence, mask=mask, generator=generator,
            )  # fmt: skip

    def joints_and_keypoints(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        v = self.variables
        T = v.num_frames
        betas = v.betas[None].expand(T, -1)
        pose = v.body_pose.reshape(T, 69)
        if self.face is None:
            return self.body.joints(betas, v.global_orient, pose, v.transl, check_values=False), None
        out = self.body.forward(betas, v.global_orient, pose, v.transl, vertex_ids=self.face, check_values=False)
        return out.joints, self.keypoint_map.combine(out.joints, out.vertices)

    def __call__(self, stage: int) -> dict[str, torch.Tensor]:
        v = self.variables
        losses: dict[str, torch.Tensor] = {}
        motion = v.motion()
        contact = motion.contacts.detach()
        if self.sds is not None and stage > 0:  # no gradient on stage 1's variables: skipped there
            losses["coin_sds"] = self.sds(LossInputs(joints_world=v.transl, motion=fit_init.window_motion(self.plan, motion)))
            # Lcontact's labels: the contacts of COIN-SDS's pseudo ground truth (Sec. 3.3)
            last = self.sds.last
            pseudo = self.prior.decode_world(last.pseudo_gt, last.frame)
            contact = fit_init.blend(self.plan, pseudo.contacts.detach()).clamp(0.0, 1.0)
        joints, keypoints = self.joints_and_keypoints()
        R_slam, c_slam = v.slam_cameras()  # once per step: projection, HSR and smoothness share them
        R_w2c, t_w2c = v.world_to_camera((R_slam, c_slam))
        inputs = LossInputs(
            joints_world=joints, R_w2c=R_w2c, t_w2c=t_w2c, K=self.K, keypoints_world=keypoints,
            keypoints2d=self.keypoints2d, keypoints_conf=self.keypoints_conf, joints3d=self.joints3d,
            joints3d_conf=self.joints3d_conf, contact=contact, betas=v.betas,
            R_c2w_slam=R_slam, t_c2w_slam=c_slam, scale=v.scale(), world_from_slam=(v.R0(), v.t0()),
            person_box=self.boxes,
        )  # fmt: skip
        values = self.body_terms.values(inputs)
        for i, name in enumerate(BODY_TERMS):
            if self.body_terms.weights[name] > 0:
                losses[name] = self.body_terms.weights[name] * values[i]
        losses["beta"] = self.beta_term(inputs)
        if self.hsr is not None:
            inputs.points_slam, inputs.seen = self.points, self.seen
            losses["hsr"] = self.hsr(inputs)
        if stage == 2 and self.camera_term.weight > 0:
            # Smoothness of the cameras, not of the scale: with s detached, shrinking the whole
            # trajectory (which would shrink every acceleration) is not a way to lower it.
            R0 = v.R0()
            R_c2w, centre = R0 @ R_slam, v.scale().detach() * c_slam @ R0.T.detach()
            R_cw, t_cw = invert_rigid(R_c2w, centre)
            losses["camera_smooth"] = self.camera_term(LossInputs(joints_world=joints, R_w2c=R_cw, t_w2c=t_cw))
        if stage == 2 and self.config.weight("camera_anchor") > 0:
            # SLAM is good frame to frame; its corrections should need evidence. Smoothness alone
            # lets them drift together (a measured 60-step fit lost camera accuracy that way).
            # Rotation [rad^2] and the metric translation [m^2] of the corrections, per frame.
            anchor = v.cam_rotation.square().sum(-1) + (v.scale().detach() * v.cam_translation).square().sum(-1)
            losses["camera_anchor"] = self.config.weight("camera_anchor") * anchor.mean()
        return losses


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
) -> FitResult:
    """Fit the world motion and cameras of ``observations`` (an Observations).

    Args:
        config: FitConfig (None: the defaults).
        out_dir: folder for checkpoints and config.json (None: no checkpoints).
        resume: continue from the checkpoint in ``out_dir`` (a fresh start when there is none).
        prior: a MotionPrior with a control branch (None: the shipped prior).
        body: the BodyModel (None: the built-in body).
        callback: called with a FitProgress after every step (raise from it to stop a fit).
    """
    from coin_warp.data.observations import Observations

    if not isinstance(observations, Observations):
        raise InputError(f"observations: expected an Observations, got {type(observations).__name__}")
    config = config or FitConfig()
    config.check()
    if resume and out_dir is None:
        raise InputError("resume: needs out_dir, the folder holding the checkpoint")
    device = config.device
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model(device=device)
    if prior is None:
        from coin_warp.prior import load_default_prior

        prior = load_default_prior(device=device)
    if not prior.has_control:
        raise InputError("prior: the fitter needs a prior with a control branch (COIN-SDS and the init use it)")
    wanted = torch.device(device)
    for name, where in (("body", body.v_template.device), ("prior", prior.device)):
        if where.type != wanted.type or (wanted.index is not None and where != wanted):
            raise InputError(f"{name}: expected it on the fit's device {device!r}, got one on {where} (load it with device={device!r})")
    if config.overlap >= prior.window:
        raise InputError(f"overlap: expected fewer than the prior's window ({prior.window}) frames, got {config.overlap}")

    plan = plan_windows(observations.num_frames, prior.window, config.overlap)
    if plan.padded:
        log.info("%d frames: one window of %d, padded by repeating the last frame", plan.num_frames, plan.length)
    generator = torch.Generator().manual_seed(config.seed)
    variables = fit_init.lift(observations, body, device=device)
    saved = ckpt.load_checkpoint(out_dir, device) if resume else None
    if resume and saved is None:
        log.warning("resume: no checkpoint in %s, starting afresh", out_dir)
    if saved is not None:
        tensors, state = saved
        if state["num_frames"] != observations.num_frames:
            raise InputError(f"resume: the checkpoint is of {state['num_frames']} frames, these observations have {observations.num_frames}")
        variables.load_state({k[len("var.") :]: v for k, v in tensors.items() if k.startswith("var.")})
        generator.set_state(tensors["rng"])
        init, history, start_stage, start_step = state["init"], state["history"], state["stage"], state["step"]
        init = {k: np.asarray(v) for k, v in init.items()}
        init["scale"] = float(init["scale"])
    else:
        tensors = {}
        if config.init_denoise:
            _, mask = fit_init.evidence(observations, plan, device=device)
            variables.set_motion(
                fit_init.denoise(
                    prior, plan, variables.motion(), mask, method=config.init_sampling, steps=config.init_steps,
                    generator=generator,
                )
            )  # fmt: skip
        init = _snapshot(variables, body)
        history = {f"stage{i + 1}": [] for i in range(3)}
        start_stage, start_step = 0, 0
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, "config.json"), "w") as f:
            json.dump(config.to_json(), f, indent=1)

    objective = Objective(observations, config, variables, body, prior, plan, generator)
    bar = tqdm(total=sum(config.steps), desc="fit", unit="step", disable=not progress)
    bar.update(sum(config.steps[:start_stage]) + start_step)

    def save(stage: int, step: int, optimizer) -> None:
        if out_dir is None:
            return
        tensors = {f"var.{k}": v for k, v in variables.state().items()}
        tensors["rng"] = generator.get_state()
        if optimizer is not None:
            tensors.update(ckpt.optimizer_tensors(optimizer))
        jsonable_init = {k: np.asarray(v).tolist() for k, v in init.items()}
        ckpt.save_checkpoint(out_dir, tensors, {
            "stage": stage, "step": step, "num_frames": observations.num_frames, "history": history,
            "init": jsonable_init, "config": config.to_json(),
        })  # fmt: skip

    parallax = camera_parallax(variables, observations)
    fixed = {id(variables.params["log_scale"])} if parallax < config.min_camera_parallax else set()
    if fixed:
        log.info("the SLAM camera moves %.1f %% of its distance to the person (< %.1f %%): the scale is unobservable "
                 "and stays at %.3f", 100 * parallax, 100 * config.min_camera_parallax, float(variables.scale().detach()))  # fmt: skip
    for stage in range(start_stage, 3):
        name = f"stage{stage + 1}"
        params = [p for group in STAGE_GROUPS[stage] for p in variables.group(group) if id(p) not in fixed]
        optimizer = torch.optim.Adam(params, lr=float(config.lrs[stage]))
        first = start_step if stage == start_stage else 0
        if first > 0:
            ckpt.restore_optimizer(optimizer, tensors)
        for step in range(first, config.steps[stage]):
            optimizer.zero_grad(set_to_none=True)
            losses = objective(stage)
            total = sum(losses.values())
            total.backward()
            optimizer.step()
            record = {k: float(v.detach()) for k, v in losses.items()}
            record["total"] = float(total.detach())
            if not np.isfinite(record["total"]):
                raise FloatingPointError(f"{name} step {step}: the loss became {record}")
            history[name].append(record)
            bar.update(1)
            bar.set_postfix_str(f"{name} loss {record['total']:.4g}")
            if config.checkpoint_every and (step + 1) % config.checkpoint_every == 0 and step + 1 < config.steps[stage]:
                save(stage, step + 1, optimizer)
            if callback is not None:
                callback(FitProgress(stage, step, record))
        save(stage + 1, 0, None)  # the stage is done: the next one starts with a fresh Adam
    bar.close()
    return _result(variables, body, history, init)


@torch.no_grad()
def _snapshot(variables: FitVariables, body) -> dict:
    T = variables.num_frames
    joints = body.joints(variables.betas[None].expand(T, -1), variables.global_orient, variables.body_pose.reshape(T, 69), variables.transl)
    return {
        "joints": joints.cpu().numpy(), "cam_to_world": variables.cam_to_world_matrices().cpu().numpy(),
        "scale": float(variables.scale()),
    }  # fmt: skip


@torch.no_grad()
def _result(variables: FitVariables, body, history: dict, init: dict) -> FitResult:
    motion = variables.motion()
    snap = _snapshot(variables, body)
    to_np = lambda t: t.detach().cpu().numpy()  # noqa: E731
    return FitResult(
        global_orient=to_np(motion.global_orient), body_pose=to_np(motion.body_pose), transl=to_np(motion.transl),
        contacts=to_np(motion.contacts), betas=to_np(variables.betas), joints=snap["joints"],
        cam_to_world=snap["cam_to_world"], scale=snap["scale"], R0=to_np(variables.R0()), h0=float(variables.h0),
        history=history, init=init,
    )  # fmt: skip


def camera_parallax(variables: FitVariables, observations: Observations) -> float:
    """The farthest the SLAM camera gets from its first position, at the current scale, over
    the median distance of the person (the camera-space estimate's root) from the camera."""
    c = variables.slam.c.detach()
    baseline = float((c - c[0]).norm(dim=-1).max() * variables.scale().detach())
    valid = np.asarray(observations.valid, dtype=bool)
    depth = np.linalg.norm(np.asarray(observations.smpl_transl)[valid], axis=-1)
    return baseline / max(float(np.median(depth)) if depth.size else 1.0, 1e-6)


__all__ = ["DEFAULT_WEIGHTS", "FitConfig", "FitProgress", "FitResult", "GROUPS", "fit"]
