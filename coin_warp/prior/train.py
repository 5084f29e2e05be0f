"""Training the prior: the backbone on motion windows, then the control branch.

Phase "backbone": the MDM-style denoiser learns x0 from x_n on random canonical windows
(loss: MSE on normalised features, plus the same on frame-to-frame differences).
Phase "control": the backbone is frozen (eval mode, no gradients) and only the
ControlNet-style branch trains, fed the clean window with the appendix's noise and masks
as the control signal.  Each phase stops at its step count or wall-time budget.

Everything lands in one folder: prior.safetensors + prior.json (the model, loadable by
``load_prior``), train_config.json, train_log.json, loss_curves.png, and
train_state.safetensors/.json for ``resume``.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterable
from contextlib import nullcontext
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

from coin_warp.motion import layout
from coin_warp.motion.kinematics import feature_joint_positions
from coin_warp.motion.normalize import FeatureNormalizer
from coin_warp.motion.windows import FrameBank, MotionClipLike
from coin_warp.prior.augment import noisy_condition, random_feature_mask
from coin_warp.prior.control import ControlBranch, ControlledDenoiser
from coin_warp.prior.denoiser import MotionDenoiser
from coin_warp.prior.model import MotionPrior, load_prior, save_prior
from coin_warp.prior.schedule import NoiseSchedule
from coin_warp.prior.train_config import TrainConfig
from coin_warp.prior.train_state import ExponentialMovingAverage, load_train_state, restore, save_train_state
from coin_warp.validate import InputError

log = logging.getLogger(__name__)

CONFIG_JSON = "train_config.json"
LOG_JSON = "train_log.json"
LOSS_PNG = "loss_curves.png"
CORPUS_CACHE = "corpus_cache.safetensors"
PHASES = ("backbone", "control")
_VAL_WINDOWS = 256


# ---------------------------------------------------------------------- data
def procedural_corpus(config: TrainConfig, cache_dir: Path | None = None) -> list[MotionClipLike]:
    """The synthetic world's motion corpus (coin_warp.data.synth.motions), cached in ``cache_dir``.

    The cache spares a resumed or repeated run from regenerating it.
    """
    key = f"{config.corpus_clips}-{config.corpus_frames}-{config.corpus_seed}"
    cache = None if cache_dir is None else cache_dir / CORPUS_CACHE
    if cache is not None and cache.is_file():
        with safe_open(str(cache), framework="pt") as f:
            cached_key = (f.metadata() or {}).get("key")
        if cached_key == key:
            return _clips_from_tensors(load_file(str(cache)))
    from coin_warp.data.synth.motions import motion_corpus

    start = time.perf_counter()
    clips = motion_corpus(config.corpus_clips, config.corpus_frames, config.corpus_seed)
    log.info(
        "procedural corpus: %d clips x %d frames in %.1f s",
        len(clips),
        config.corpus_frames,
        time.perf_counter() - start,
    )
    if cache is not None:
        save_file(_clips_to_tensors(clips), str(cache), metadata={"key": key})
    return clips


def amass_corpus(folder: str | Path, *, progress: bool = True) -> list[MotionClipLike]:
    """Every AMASS sequence under ``folder`` (recursively) as a 30 fps MotionClip.

    Loaded by the data area's loader (coin_warp.data.amass: Z-up to Y-up, feet on the ground,
    contacts).
    """
    from coin_warp.body import load_body_model
    from coin_warp.data.amass import load_amass_motion

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"--amass: no folder {folder}")
    # AMASS keeps each subject's shape in a pose-less shape.npz beside the sequences.
    paths = sorted(p for p in folder.rglob("*.npz") if p.name != "shape.npz")
    if not paths:
        raise InputError(f"--amass: no AMASS .npz sequences under {folder}")
    body = load_body_model()
    clips = [load_amass_motion(str(p), body=body) for p in tqdm(paths, desc="AMASS", unit="file", disable=not progress)]
    log.info("AMASS: %d sequences, %d frames at 30 fps from %s", len(clips), sum(len(c.transl) for c in clips), folder)
    return clips


def _clips_to_tensors(clips) -> dict[str, torch.Tensor]:
    def cat(name: str) -> torch.Tensor:
        return torch.as_tensor(
            np.ascontiguousarray(np.concatenate([np.asarray(getattr(c, name), np.float32) for c in clips]))
        )

    return {
        "global_orient": cat("global_orient"), "body_pose": cat("body_pose"), "transl": cat("transl"),
        "contacts": cat("contacts"), "lengths": torch.tensor([len(c.transl) for c in clips]),
        "fps": torch.tensor([float(c.fps) for c in clips], dtype=torch.float64),
    }  # fmt: skip


def _clips_from_tensors(t: dict[str, torch.Tensor]) -> list[SimpleNamespace]:
    ends = np.cumsum(t["lengths"].numpy())
    out = []
    for end, length, fps in zip(ends, t["lengths"].numpy(), t["fps"].numpy(), strict=False):
        part = slice(int(end - length), int(end))
        arrays = {k: t[k][part].numpy() for k in ("global_orient", "body_pose", "transl", "contacts")}
        out.append(SimpleNamespace(**arrays, fps=float(fps)))
    return out


def split_clips(clips: list, val_fraction: float) -> tuple[list, list]:
    """Every k-th clip to validation (k = 1 / val_fraction), the rest to training."""
    if not 0.0 <= val_fraction < 1.0:
        raise InputError(f"val_fraction: expected [0, 1), got {val_fraction}")
    if val_fraction == 0.0 or len(clips) < 2:
        return clips, []
    every = max(2, round(1.0 / val_fraction))
    return [c for i, c in enumerate(clips) if i % every], [c for i, c in enumerate(clips) if not i % every]


def fit_normalizer(bank: FrameBank, config: TrainConfig) -> FeatureNormalizer:
    """The feature normaliser fitted on (at most 20000) strided windows of ``bank``."""
    stride = max(1, bank.length // 4)
    starts = bank.strided_starts(stride)
    if len(starts) > 20000:  # statistics of a subset are as good and much cheaper
        starts = starts[
            torch.randperm(len(starts), generator=torch.Generator().manual_seed(config.seed))[:20000].to(starts.device)
        ]
    fitted = FeatureNormalizer.fit(bank.windows(starts), min_std=config.min_std)
    if config.max_transl_std is None:
        return fitted
    std = fitted.std.clone()
    std[layout.TRANSL] = std[layout.TRANSL].clamp_max(config.max_transl_std)
    return FeatureNormalizer(fitted.mean, std)


# ---------------------------------------------------------------------- losses
def loss_weights(config: TrainConfig) -> torch.Tensor:
    """(F,) per-dim loss weights, mean 1.

    The root's translation and orientation move every joint, so they weigh ``root_weight`` times a
    body joint's dims, and the translation ``trajectory_weight`` times more again.
    """
    weights = torch.ones(layout.FEATURE_DIM)
    weights[: layout.ROOT_ORIENT.stop] = config.root_weight
    weights[layout.TRANSL] *= config.trajectory_weight
    return weights / weights.mean()


def diffusion_loss(
    pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, velocity_weight: float
) -> torch.Tensor:
    """Weighted MSE on x0, plus ``velocity_weight`` x the same on frame-to-frame differences.

    pred, target: (B, T, F) normalised features; weights: (F,) per-dim weights.
    """
    pred = pred.float()
    loss = torch.mean((pred - target) ** 2 * weights)
    if velocity_weight:
        loss = loss + velocity_weight * torch.mean((pred.diff(dim=1) - target.diff(dim=1)) ** 2 * weights)
    return loss


FOOT_STEP = 0.01  # [m] per frame (0.3 m/s at 30 fps): the foot-contact loss's unit of displacement


def foot_contact_loss(
    pred: torch.Tensor, target: torch.Tensor, normalizer: FeatureNormalizer, window_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """MDM's foot-contact loss: motion of the predicted contact joints where the data says contact.

    The mean squared displacement of those joints between two consecutive frames that the data
    labels in contact, in units of FOOT_STEP.

    pred, target: (B, T, F) normalised features (the network's x0 and the clean window).
    window_weights: (B,) optional weight of each window's pairs.
    """
    feet = feature_joint_positions(normalizer.denormalize(pred.float()))  # (B, T, 4, 3) canonical [m]
    step = feet.diff(dim=1) / FOOT_STEP
    labels = normalizer.denormalize(target.float())[..., layout.CONTACTS] > 0.5
    both = (labels[:, 1:] & labels[:, :-1]).to(step.dtype)
    per_pair = both * step.square().sum(-1)
    if window_weights is not None:
        per_pair = per_pair * window_weights.to(per_pair).reshape(-1, 1, 1)
    return per_pair.sum() / both.sum().clamp_min(1.0)


class _Batches:
    """Training and validation batches of one phase: windows, steps, noise and (control) conditions."""

    def __init__(self, phase, bank, val_bank, normalizer, schedule, config, device, seed):
        self.phase, self.bank, self.normalizer, self.schedule, self.config = phase, bank, normalizer, schedule, config
        self.device = device
        self.generator = torch.Generator(device=device).manual_seed(seed)
        val_source = val_bank if val_bank is not None else bank
        starts = val_source.strided_starts(max(1, bank.length // 2))[:_VAL_WINDOWS]
        cpu = torch.Generator().manual_seed(12345)
        self.val = self._make(normalizer.normalize(val_source.windows(starts)), cpu)

    def _make(self, x0: torch.Tensor, generator: torch.Generator) -> dict[str, torch.Tensor]:
        B, T, _ = x0.shape
        on_cpu = generator.device.type == "cpu"
        dev = lambda t: t.to(self.device)  # noqa: E731
        n = dev(torch.randint(self.schedule.num_steps, (B,), generator=generator, device=generator.device))
        noise = dev(torch.randn(x0.shape, generator=generator, device=generator.device))
        batch = {"x0": x0, "n": n, "x_t": self.schedule.q_sample(x0, n, noise)}
        if self.phase == "control":
            x0_g = x0.cpu() if on_cpu else x0
            batch["control"] = dev(noisy_condition(x0_g, self.normalizer, self.config.augmentation, generator))
            batch["mask"] = dev(random_feature_mask(B, T, self.config.augmentation, generator, generator.device))
        return batch

    def next(self) -> dict[str, torch.Tensor]:
        x0 = self.normalizer.normalize(self.bank.random_windows(self.config.batch_size, self.generator))
        return self._make(x0, self.generator)


def _predict(denoiser: ControlledDenoiser, batch: dict, phase: str) -> torch.Tensor:
    # Batches are the loop's own: skip the NaN scans, each a device sync.
    if phase == "backbone":
        return denoiser.backbone(batch["x_t"], batch["n"], check_finite=False)
    return denoiser(batch["x_t"], batch["n"], batch["control"], batch["mask"], check_finite=False)


# ---------------------------------------------------------------------- the loop
def _run_phase(
    phase: str,
    prior: MotionPrior,
    batches: _Batches,
    config: TrainConfig,
    out: Path,
    history: list[dict],
    resume_state: tuple[dict, dict] | None,
    progress: bool,
) -> None:
    denoiser = prior.denoiser
    if phase == "backbone":
        module, lr, steps, budget = denoiser.backbone, config.lr, config.backbone_steps, config.backbone_budget_s
    else:
        module, lr, steps, budget = denoiser.control, config.control_lr, config.control_steps, config.control_budget_s
        denoiser.backbone.requires_grad_(False)
        denoiser.backbone.eval()
    module.requires_grad_(True).train()  # a loaded prior comes frozen
    params = list(module.parameters())
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=config.weight_decay)
    warmup = max(1, config.warmup_steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: min(1.0, (s + 1) / warmup))
    decay = config.ema_decay if phase == "backbone" else config.control_ema_decay
    ema = ExponentialMovingAverage(module, decay) if decay > 0 else None
    step = 0
    if resume_state is not None:
        meta, tensors = resume_state
        step = int(meta["step"])
        if "train.rng" in tensors:  # the same batches as an uninterrupted run
            batches.generator.set_state(tensors.pop("train.rng"))
        if any(k.startswith("train.") for k in tensors):
            restore(tensors, meta, module=module, optimizer=optimizer, ema=ema)
        scheduler.last_epoch = step
        if meta.get("phase_done") and step >= steps:
            return  # finished before, and no more steps asked for
    weights = loss_weights(config).to(batches.device)

    def objective(pred: torch.Tensor, batch: dict) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(total loss, its foot-contact part or None)."""
        x0 = batch["x0"]
        loss = diffusion_loss(pred, x0, weights, config.velocity_weight)
        if not config.foot_contact_weight:
            return loss, None
        # Weighted by each window's signal fraction alpha_bar: from a heavily noised window the
        # best x0 is a blurred average of the motions it could be, whose feet rightly smear;
        # penalising them there (measured on the CPU A/B) slows every motion down.
        signal = batches.schedule.alpha_bar_at(batch["n"], pred.float()).reshape(-1)
        foot = foot_contact_loss(pred, x0, batches.normalizer, signal)
        return loss + config.foot_contact_weight * foot, foot

    use_amp = config.amp and batches.device.type == "cuda"
    autocast = (lambda: torch.autocast("cuda", dtype=torch.bfloat16)) if use_amp else nullcontext

    def averaged():
        return ema.swapped() if ema is not None else nullcontext()

    def checkpoint(phase_done: bool) -> None:
        with averaged():
            save_prior(prior, out)
        save_train_state(
            out,
            phase=phase,
            step=step,
            module=module,
            optimizer=optimizer,
            ema=ema,
            extra={"log": history, "phase_done": phase_done},
            rng=batches.generator.get_state(),
        )

    def validate() -> float:
        module.eval()
        with torch.no_grad(), averaged(), autocast():
            loss, _ = objective(_predict(denoiser, batches.val, phase), batches.val)
        module.train()
        return float(loss)

    start = time.perf_counter()
    bar = tqdm(total=steps, initial=step, desc=f"train {phase}", unit="step", disable=not progress)
    while step < steps and (budget is None or time.perf_counter() - start < budget):
        batch = batches.next()
        with autocast():
            loss, foot = objective(_predict(denoiser, batch, phase), batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()
        scheduler.step()
        if ema is not None:
            ema.update()
        step += 1
        bar.update(1)
        if step % config.log_every == 0 or step == 1:
            entry = {"phase": phase, "step": step, "loss": float(loss.detach()), "lr": scheduler.get_last_lr()[0],
                     "elapsed_s": round(time.perf_counter() - start, 2)}  # fmt: skip
            if foot is not None:
                entry["foot_loss"] = float(foot.detach())
            history.append(entry)
            bar.set_postfix(loss=f"{entry['loss']:.4f}")
        if step % config.eval_every == 0:
            history.append({"phase": phase, "step": step, "val_loss": validate()})
        if step % config.checkpoint_every == 0:
            checkpoint(phase_done=False)
    bar.close()
    elapsed = time.perf_counter() - start
    history.append({"phase": phase, "step": step, "val_loss": validate(), "phase_seconds": round(elapsed, 2)})
    log.info(
        "%s phase: %d steps in %.1f s (%.1f steps/s), val loss %.4f",
        phase,
        step,
        elapsed,
        step / max(elapsed, 1e-9),
        history[-1]["val_loss"],
    )
    if ema is not None:
        ema.copy_to_module()  # the averaged weights are the phase's result
    checkpoint(phase_done=True)


def train_prior(
    config: TrainConfig,
    out_dir: str | Path,
    *,
    clips: Iterable[MotionClipLike] | None = None,
    resume: bool = False,
    device: str | torch.device | None = None,
    progress: bool = True,
) -> MotionPrior:
    """Train (or resume training) the prior and its control branch; returns the trained prior.

    Args:
        config: the run's configuration.  On resume it must describe the same model as the
            saved run; its step counts and budgets may extend it.
        out_dir: folder for the model, logs, loss curves and resumable state.
        clips: training clips (e.g. an AMASS loader's); default: the procedural corpus.
        resume: continue the run saved in ``out_dir`` where it stopped (same batches as an
            uninterrupted run: the batch generator's state is saved with the weights).
        device: default CUDA when present, else the CPU.
    """
    wall = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    state = load_train_state(out) if resume else None
    if state is not None:
        _check_same_model(TrainConfig.from_dict(json.loads((out / CONFIG_JSON).read_text())), config)
    (out / CONFIG_JSON).write_text(json.dumps(config.to_dict(), indent=2))
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True

    data_start = time.perf_counter()
    clips = procedural_corpus(config, out) if clips is None else list(clips)
    train_clips, val_clips = split_clips(list(clips), config.val_fraction)
    bank = FrameBank(train_clips, config.window, device=device, heading_from=config.canonical_heading)
    val_bank = (
        FrameBank(val_clips, config.window, device=device, heading_from=config.canonical_heading) if val_clips else None
    )
    data_seconds = time.perf_counter() - data_start
    log.info(
        "data: %d training clips (%d frames), %d validation clips, %.1f s",
        bank.num_clips,
        bank.num_frames,
        len(val_clips),
        data_seconds,
    )

    schedule = NoiseSchedule(config.diffusion_steps, config.schedule_kind)
    if state is not None:
        # Phases before the saved one are final (the control branch was copied from the
        # backbone); the saved phase continues from its step; later phases start afresh.
        meta = state[0]
        history = meta.get("log", [])
        prior = load_prior(out, device=device)
        todo = PHASES[PHASES.index(meta["phase"]) :]
    elif config.init_from is not None:
        history, todo = [], PHASES
        torch.manual_seed(config.seed)
        prior = initial_prior(config, device)
    else:
        history, todo = [], PHASES
        torch.manual_seed(config.seed)
        normalizer = fit_normalizer(bank, config)
        backbone = MotionDenoiser(config.denoiser).to(device)
        prior = MotionPrior(
            ControlledDenoiser(backbone), normalizer, schedule, window=config.window,
            canonical_heading=config.canonical_heading,
        )  # fmt: skip

    prior.info.update(
        preset=config.preset, device=str(device), training_clips=bank.num_clips, training_frames=bank.num_frames
    )
    for name in todo:
        if name == "control" and prior.denoiser.control is None:
            prior.denoiser.control = ControlBranch(prior.denoiser.backbone, config.copied_blocks).to(device)
        phase_state = state if state is not None and state[0]["phase"] == name else None
        seed = config.seed + 1000 * (PHASES.index(name) + 1)
        batches = _Batches(name, bank, val_bank, prior.normalizer, schedule, config, device, seed)
        _run_phase(name, prior, batches, config, out, history, phase_state, progress)
    prior.denoiser.eval()
    prior.info["phase_seconds"] = {e["phase"]: e["phase_seconds"] for e in history if "phase_seconds" in e}
    prior.info["phase_steps"] = {p: _last_step(history, p) for p in PHASES}
    prior.info["data_seconds"] = round(data_seconds, 2)
    save_prior(prior, out)
    total = time.perf_counter() - wall
    summary = {"config": config.to_dict(), **prior.info, "total_seconds": round(total, 2), "log": history}
    (out / LOG_JSON).write_text(json.dumps(summary, indent=1))
    plot_loss_curves(history, out / LOSS_PNG)
    log.info("prior trained in %.1f s (data %.1f s); artefacts in %s", total, data_seconds, out)
    return prior


def initial_prior(config: TrainConfig, device: torch.device) -> MotionPrior:
    """The trained prior ``config.init_from`` names, checked to be the model ``config`` describes.

    Its normaliser comes with it (the network was trained against it: this config's
    ``max_transl_std`` and ``min_std`` do not refit it).
    """
    from coin_warp.prior.model import DEFAULT_WEIGHTS_DIR

    source = DEFAULT_WEIGHTS_DIR if config.init_from == "shipped" else Path(config.init_from)
    if not source.is_dir():
        raise InputError(
            f"init_from: expected 'shipped' or a trained prior's folder, got {config.init_from!r} (no such folder)"
        )
    prior = load_prior(source, device=device)
    ours = {"denoiser": config.denoiser.to_dict(), "window": config.window, "diffusion_steps": config.diffusion_steps,
            "schedule_kind": config.schedule_kind}  # fmt: skip
    theirs = {"denoiser": prior.denoiser.config.to_dict(), "window": prior.window,
              "diffusion_steps": prior.schedule.num_steps, "schedule_kind": prior.schedule.kind}  # fmt: skip
    changed = [k for k in ours if ours[k] != theirs[k]]
    if prior.has_control and prior.denoiser.control.copied_blocks != config.copied_blocks:
        changed.append("copied_blocks")
    if changed:
        raise InputError(
            f"init_from: the prior in {source} has a different {', '.join(changed)} than this configuration"
        )
    if prior.canonical_heading != config.canonical_heading:
        # Continuing is how a prior moves to the other canonical heading: the network relearns
        # where the window faces, everything else carries over.
        log.info("canonical heading: %s -> %s", prior.canonical_heading, config.canonical_heading)
        prior.canonical_heading = config.canonical_heading
    earlier = {k: v for k, v in prior.info.items() if k != "continued_from"}
    prior.info = {"continued_from": [*prior.info.get("continued_from", []), earlier]}
    log.info("initialised from the trained prior in %s", source)
    return prior


def _check_same_model(saved: TrainConfig, new: TrainConfig) -> None:
    """Resuming may change step counts, budgets and rates, not what the model is."""
    fixed = ("denoiser", "copied_blocks", "diffusion_steps", "schedule_kind", "window", "min_std", "max_transl_std",
             "canonical_heading")  # fmt: skip
    changed = [k for k in fixed if getattr(saved, k) != getattr(new, k)]
    if changed:
        raise InputError(
            f"resume: the saved run has different {', '.join(changed)}; use the same configuration or a new --out"
        )


def _last_step(history: list[dict], phase: str) -> int:
    return max((e["step"] for e in history if e["phase"] == phase), default=0)


def plot_loss_curves(history: list[dict], path: Path) -> None:
    """Training (thin) and validation (dots) loss of both phases, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, phase in zip(axes, PHASES, strict=False):
        train = [(e["step"], e["loss"]) for e in history if e["phase"] == phase and "loss" in e]
        val = [(e["step"], e["val_loss"]) for e in history if e["phase"] == phase and "val_loss" in e]
        if train:
            ax.plot(*zip(*train, strict=False), lw=0.8, label="train")
        if val:
            ax.plot(*zip(*val, strict=False), "o-", ms=3, label="validation")
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_title(f"{phase} phase: x0 loss")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
