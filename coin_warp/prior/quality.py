"""Evidence that the prior is good: its samples' motion statistics and how well it follows control.

The motion statistics of samples against the training data, and how closely controlled
denoising follows the visible control.

1. Unconditional samples (DDPM through every step, by default) vs training windows: foot
   skating (horizontal speed of foot joints while on the ground), joint speeds, joint
   accelerations and root height; distributions compared by their 1-Wasserstein distance.
2. Control: held-out windows noised to t = 0.5, then denoised with 10 DDIM steps (COIN-SDS's
   setting) with the clean window as control under several masks, and without control.
   Error on the visible dims (normalised RMSE, joint rotation angle, root position) should be
   far below the unconditioned model's; the hidden dims are judged by the same motion
   statistics as the samples.
Writes quality.json and figures (quality_distributions.png, quality_control.png,
quality_samples.png) into one folder.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from coin_warp.bench.common import device_name
from coin_warp.body import skeleton
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.motion import layout
from coin_warp.motion.kinematics import joint_positions
from coin_warp.motion.representation import unpack_motion
from coin_warp.motion.windows import PRIOR_FPS, FrameBank
from coin_warp.prior.augment import AugmentationConfig, noisy_condition, random_visibility
from coin_warp.prior.model import MotionPrior
from coin_warp.prior.sampling import sample

log = logging.getLogger(__name__)

GROUND_MARGIN = 0.02  # [m] a foot joint this close to its planted height counts as on the ground
SKATE_SPEED = 0.3  # [m/s] a foot on the ground moving faster than this skates


@dataclass
class QualityConfig:
    """Sample counts, sampler settings and seed of the prior's quality report."""

    num_samples: int = 64
    # Unconditional samples: DDPM through every step. 50 deterministic DDIM steps (or 50-100
    # stochastic ones) gave the shipped prior's samples a third of the data's joint speed
    # (0.45 against 1.18 m/s); the full DDPM chain gives 1.47 (docs/prior.md).
    sample_method: str = "ddpm"
    sample_steps: int = 50  # DDIM steps, when sample_method is "ddim"
    control_t: float = 0.5
    control_steps: int = 10  # DDIM steps from control_t (COIN-SDS uses 10)
    control_windows: int = 64
    data_windows: int = 512
    seed: int = 0


# ---------------------------------------------------------------------- statistics
def foot_floor(joints: torch.Tensor) -> torch.Tensor:
    """(4,) height [m] of each contact joint when its foot is planted.

    The 5th percentile of its height over (N, T, 24, 3) joints (how low a foot joint sits depends
    on the body the data was made with, so it is read off the training data, then applied to every
    motion).
    """
    heights = joints[..., list(skeleton.CONTACT_JOINTS), 1].detach().double().cpu().reshape(-1, 4)
    return torch.quantile(heights, 0.05, dim=0)


def motion_statistics(
    joints: torch.Tensor, contacts: torch.Tensor, floor: torch.Tensor, fps: float = PRIOR_FPS
) -> dict[str, np.ndarray]:
    """Per-frame statistics of (N, T, 24, 3) joints [m], flattened to 1-D arrays.

    contacts: (N, T, 4) the motion's own contact labels (the prior generates them too): a
        foot joint labelled in contact in two consecutive frames should not move.
    floor: (4,) planted height of each contact joint (``foot_floor`` of the training data).
    """
    j = joints.detach().double().cpu()
    contacts = contacts.detach().cpu()
    vel = j.diff(dim=1) * fps  # (N, T-1, 24, 3)
    accel = vel.diff(dim=1) * fps
    feet = list(skeleton.CONTACT_JOINTS)
    height = j[:, :, feet, 1]  # (N, T, 4)
    low = height < floor.double() + GROUND_MARGIN
    grounded = low[:, 1:] & low[:, :-1]
    foot_speed = vel[:, :, feet][..., [0, 2]].norm(dim=-1)  # horizontal (N, T-1, 4)
    return {
        "joint_speed": vel.norm(dim=-1).flatten().numpy(),
        "joint_accel": accel.norm(dim=-1).flatten().numpy(),
        "root_height": j[:, :, 0, 1].flatten().numpy(),
        "ground_foot_speed": foot_speed[grounded].numpy(),
        "contact_foot_speed": foot_speed[(contacts[:, 1:] > 0.5) & (contacts[:, :-1] > 0.5)].numpy(),
        "ground_fraction": np.array([float(grounded.double().mean())]),
        "contact_fraction": np.array([float((contacts > 0.5).double().mean())]),
    }


def summarise(stats: dict[str, np.ndarray]) -> dict[str, float]:
    """Means, 95th percentiles and ratios of ``motion_statistics``'s arrays (NaN where a foot set is empty)."""
    g, c = stats["ground_foot_speed"], stats["contact_foot_speed"]
    return {
        "joint_speed_mean": float(stats["joint_speed"].mean()),
        "joint_speed_p95": float(np.percentile(stats["joint_speed"], 95)),
        "joint_accel_mean": float(stats["joint_accel"].mean()),
        "root_height_mean": float(stats["root_height"].mean()),
        "root_height_std": float(stats["root_height"].std()),
        "foot_ground_fraction": float(stats["ground_fraction"][0]),
        "foot_skating_speed_mean": float(g.mean()) if g.size else float("nan"),
        "foot_skating_ratio": float((g > SKATE_SPEED).mean()) if g.size else float("nan"),
        "contact_fraction": float(stats["contact_fraction"][0]),
        "contact_foot_speed_mean": float(c.mean()) if c.size else float("nan"),
        "contact_skating_ratio": float((c > SKATE_SPEED).mean()) if c.size else float("nan"),
    }


def wasserstein_1d(a: np.ndarray, b: np.ndarray) -> float:
    """1-Wasserstein distance of two 1-D samples: the area between their empirical CDFs."""
    a, b = np.sort(a), np.sort(b)
    grid = np.sort(np.concatenate([a, b]))
    cdf_a = np.searchsorted(a, grid[:-1], side="right") / a.size
    cdf_b = np.searchsorted(b, grid[:-1], side="right") / b.size
    return float(np.sum(np.abs(cdf_a - cdf_b) * np.diff(grid)))


def distances(reference: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> dict[str, float]:
    """1-Wasserstein distances between the per-frame distributions [m/s, m/s^2, m]."""
    keys = ("joint_speed", "joint_accel", "root_height", "ground_foot_speed", "contact_foot_speed")
    return {
        f"w1_{k}": wasserstein_1d(reference[k], other[k]) if other[k].size and reference[k].size else float("nan")
        for k in keys
    }


# ---------------------------------------------------------------------- control
def control_masks(batch: int, frames: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """(B, T, F) visibility masks of the evaluation, by name."""
    ones_traj = torch.ones(batch, frames, dtype=torch.bool)
    ones_joints = torch.ones(batch, frames, skeleton.NUM_JOINTS, dtype=torch.bool)
    lower = ones_joints.clone()
    lower[..., list(layout.LOWER_BODY_JOINTS)] = False
    no_root = ones_joints.clone()
    no_root[..., 0] = False
    traj, joints = random_visibility(batch, AugmentationConfig(), generator)
    return {
        "all visible": layout.feature_mask(ones_traj, ones_joints),
        "trajectory hidden": layout.feature_mask(~ones_traj, ones_joints),
        "trajectory + root hidden": layout.feature_mask(~ones_traj, no_root),
        "lower body hidden": layout.feature_mask(ones_traj, lower),
        "random (appendix)": layout.feature_mask(
            traj[:, None].expand(-1, frames), joints[:, None].expand(-1, frames, -1)
        ),
    }


def _motion_summary(motion, floor: torch.Tensor) -> dict[str, float]:
    return summarise(motion_statistics(joint_positions(motion), motion.contacts, floor))


def _rotation_angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between (..., 3) axis-angle rotations [deg]."""
    rel = axis_angle_to_matrix(a).transpose(-1, -2) @ axis_angle_to_matrix(b)
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.arccos(cos))


def _errors(prior: MotionPrior, out: torch.Tensor, x0: torch.Tensor, mask: torch.Tensor) -> dict[str, float]:
    """Errors of denoised (B, T, F) features against the clean window, on visible and hidden dims."""
    res = {}
    trajectory = torch.zeros(x0.shape[-1], dtype=mask.dtype, device=mask.device)
    trajectory[layout.TRANSL] = 1
    for name, m in (("visible", mask), ("hidden", 1 - mask)):
        count = float(m.sum())
        res[f"{name}_rmse_normalised"] = float((((out - x0) * m) ** 2).sum() / count) ** 0.5 if count else float("nan")
        # the trajectory dims alone: their normalised error is metres over the corpus's
        # ~2 m spread, so they can lag the rest and deserve their own number
        mt = m * trajectory
        count = float(mt.sum())
        res[f"{name}_trajectory_rmse_normalised"] = (
            float((((out - x0) * mt) ** 2).sum() / count) ** 0.5 if count else float("nan")
        )
    a, b = prior.decode(out), prior.decode(x0)
    angles = _rotation_angle_deg(
        torch.cat([a.global_orient[..., None, :], a.body_pose], -2),
        torch.cat([b.global_orient[..., None, :], b.body_pose], -2),
    )
    joint_visible = torch.stack([mask[..., layout.joint_slice(j).start] for j in range(skeleton.NUM_JOINTS)], -1)
    traj_visible = mask[..., layout.TRANSL.start]
    root_err = (a.transl - b.transl).norm(dim=-1)
    for name, jm, tm in (("visible", joint_visible, traj_visible), ("hidden", 1 - joint_visible, 1 - traj_visible)):
        res[f"{name}_joint_angle_deg"] = float((angles * jm).sum() / jm.sum()) if float(jm.sum()) else float("nan")
        res[f"{name}_root_position_m"] = float((root_err * tm).sum() / tm.sum()) if float(tm.sum()) else float("nan")
    return res


def _denoising_from_control_t(prior: MotionPrior, x0: torch.Tensor, config: QualityConfig, generator: torch.Generator):
    """(x0 on the prior's device, run): x0 noised to t = control_t, and a denoiser of that latent.

    The noise is drawn first from ``generator``; ``run(control=..., mask=...)`` denoises the latent
    with ``config.control_steps`` DDIM steps (no arguments: unconditioned).
    """
    device = prior.device
    n = prior.schedule.index_at(config.control_t)
    noise = torch.randn(x0.shape, generator=generator).to(device)
    x0 = x0.to(device)
    x_t = prior.schedule.q_sample(x0, n, noise)

    def run(**control):
        return sample(
            prior.denoiser,
            prior.schedule,
            tuple(x0.shape),
            steps=config.control_steps,
            start=n,
            x_start=x_t,
            device=device,
            **control,
        )

    return x0, run


@torch.no_grad()
def evaluate_control(
    prior: MotionPrior, x0: torch.Tensor, floor: torch.Tensor, config: QualityConfig
) -> tuple[dict, dict]:
    """Controlled vs unconditioned denoising from t = control_t, per mask (see module doc).

    floor: (4,) planted foot-joint heights (``foot_floor``) for the motion statistics.
    Returns (metrics by mask, denoised controlled features by mask).
    """
    g = torch.Generator().manual_seed(config.seed + 1)
    x0, run = _denoising_from_control_t(prior, x0, config, g)
    B, T, _ = x0.shape
    free = run()
    metrics, outputs = {}, {}
    for name, mask in control_masks(B, T, g).items():
        mask = mask.to(prior.device)
        controlled = run(control=x0, mask=mask)
        outputs[name] = controlled
        metrics[name] = {
            "controlled": _errors(prior, controlled, x0, mask),
            "unconditioned": _errors(prior, free, x0, mask),
            "controlled_motion": _motion_summary(prior.decode(controlled), floor),
        }
    return metrics, outputs


@torch.no_grad()
def evaluate_control_noise(
    prior: MotionPrior, x0: torch.Tensor, config: QualityConfig, augmentation: AugmentationConfig | None = None
) -> dict:
    """How much the branch trusts its control, clean or carrying the training's condition noise.

    Everything visible, denoised from t = control_t with the clean window as control and with the
    same window carrying the training's condition noise (the appendix's: 0.1 m on the translation
    ...), against that noisy control itself.  Equal errors for clean and noisy control mean the
    branch treats every control as carrying that noise, so its error on visible dims is the noise
    it learned to smooth away.
    """
    augmentation = augmentation or AugmentationConfig()
    g = torch.Generator().manual_seed(config.seed + 2)
    x0, run = _denoising_from_control_t(prior, x0, config, g)
    noisy = noisy_condition(x0.cpu(), prior.normalizer, augmentation, g).to(prior.device)
    mask = torch.ones_like(x0)
    return {
        "clean_control": _errors(prior, run(control=x0, mask=mask), x0, mask),
        "noisy_control": _errors(prior, run(control=noisy, mask=mask), x0, mask),
        "the_noisy_control_itself": _errors(prior, noisy, x0, mask),
    }


# ---------------------------------------------------------------------- the report
def evaluate_prior(
    prior: MotionPrior, data_clips, heldout_clips, out_dir: str | Path, config: QualityConfig | None = None
) -> dict:
    """Run both evaluations, write quality.json and the figures into ``out_dir``; returns the metrics."""
    config = config or QualityConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    g = torch.Generator().manual_seed(config.seed)
    data_bank = FrameBank(data_clips, prior.window, heading_from=prior.canonical_heading)
    pick = torch.randperm(len(data_bank.starts), generator=g)[: config.data_windows]
    data_motion = unpack_motion(data_bank.windows(data_bank.starts[pick]))
    data_joints = joint_positions(data_motion)
    floor = foot_floor(data_joints)
    data_stats = motion_statistics(data_joints, data_motion.contacts, floor)
    F = layout.FEATURE_DIM
    samples = sample(
        prior.denoiser,
        prior.schedule,
        (config.num_samples, prior.window, F),
        method=config.sample_method,
        steps=config.sample_steps,
        generator=g,
        device=prior.device,
        progress=True,
    )
    sample_motion = prior.decode(samples)
    sample_joints = joint_positions(sample_motion)
    sample_stats = motion_statistics(sample_joints, sample_motion.contacts, floor)

    held_bank = FrameBank(heldout_clips, prior.window, heading_from=prior.canonical_heading)
    held_starts = held_bank.strided_starts(prior.window)[: config.control_windows]
    held = prior.normalizer.normalize(held_bank.windows(held_starts))
    control_metrics, _ = evaluate_control(prior, held, floor, config)
    noise_metrics = evaluate_control_noise(prior, held, config)

    report = {
        "config": asdict(config),
        "evaluated_on": f"{prior.device.type}: {device_name(str(prior.device))}, torch {torch.__version__}",
        "prior": prior.info,
        "data": summarise(data_stats),
        "samples": summarise(sample_stats),
        "samples_vs_data": distances(data_stats, sample_stats),
        "control": control_metrics,
        "control_noise": noise_metrics,
    }
    (out / "quality.json").write_text(json.dumps(report, indent=2))
    _plot_distributions(data_stats, sample_stats, out / "quality_distributions.png")
    _plot_control(control_metrics, out / "quality_control.png")
    from coin_warp.prior.render import image_strip

    image_strip(sample_joints[:4].cpu().numpy(), sample_motion.contacts[:4].cpu().numpy(), out / "quality_samples.png")
    return report


def _plot_distributions(data: dict, samples: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("joint_speed", "joint speed [m/s]", (0, 6)), ("root_height", "root (pelvis) height [m]", None),
              ("ground_foot_speed", "foot speed on the ground [m/s]", (0, 3)),
              ("contact_foot_speed", "foot speed while labelled in contact [m/s]", (0, 3)),
              ("joint_accel", "joint acceleration [m/s²]", (0, 80)))  # fmt: skip
    fig, axes = plt.subplots(1, 5, figsize=(20, 3.4))
    for ax, (key, label, limits) in zip(axes, panels, strict=False):
        for stats, name in ((data, "training data"), (samples, "prior samples")):
            if stats[key].size:
                ax.hist(stats[key], bins=60, range=limits, density=True, histtype="step", lw=1.5, label=name)
        ax.set_xlabel(label)
        ax.set_yscale("log" if key != "root_height" else "linear")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_control(metrics: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(metrics)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    for ax, (key, label) in zip(
        axes,
        (
            ("visible_rmse_normalised", "error on visible dims (normalised RMSE)"),
            ("visible_joint_angle_deg", "visible joints: rotation error [deg]"),
            ("hidden_rmse_normalised", "error on hidden dims (normalised RMSE)"),
        ),
        strict=False,
    ):
        for offset, which in ((-0.2, "controlled"), (0.2, "unconditioned")):
            ax.bar(x + offset, [metrics[n][which][key] for n in names], 0.4, label=which)
        ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.legend(fontsize=8)
    fig.suptitle("denoising from t = 0.5 (10 DDIM steps), clean window as control")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """``python scripts/prior_quality.py [--weights DIR] --out DIR``."""
    from coin_warp.prior.model import load_default_prior, load_prior
    from coin_warp.prior.train import procedural_corpus
    from coin_warp.prior.train_config import TrainConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="a trained prior's folder (default: the shipped prior)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument(
        "--data-clips", type=int, default=200, help="procedural clips standing in for the training data"
    )
    parser.add_argument("--heldout-clips", type=int, default=64)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--num-samples", type=int, default=QualityConfig.num_samples)
    parser.add_argument(
        "--sample-method",
        choices=("ddpm", "ddim"),
        default=QualityConfig.sample_method,
        help="how the unconditional samples are drawn (ddpm: every step)",
    )
    parser.add_argument(
        "--sample-steps", type=int, default=QualityConfig.sample_steps, help="DDIM steps (with --sample-method ddim)"
    )
    parser.add_argument("--control-windows", type=int, default=QualityConfig.control_windows)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    prior = load_prior(args.weights, device=args.device) if args.weights else load_default_prior(device=args.device)
    cache = Path(args.weights) if args.weights else None
    # Training data: the run's cached corpus when the weights folder holds one; held out: another seed.
    train_cfg = TrainConfig(corpus_clips=args.data_clips, corpus_frames=args.frames)
    if cache is not None and (cache / "train_config.json").is_file():
        saved = TrainConfig.from_dict(json.loads((cache / "train_config.json").read_text()))
        train_cfg = TrainConfig(
            corpus_clips=saved.corpus_clips, corpus_frames=saved.corpus_frames, corpus_seed=saved.corpus_seed
        )
    data = procedural_corpus(train_cfg, cache)
    held = procedural_corpus(
        TrainConfig(
            corpus_clips=args.heldout_clips, corpus_frames=args.frames, corpus_seed=train_cfg.corpus_seed + 7919
        )
    )
    config = QualityConfig(
        num_samples=args.num_samples,
        sample_method=args.sample_method,
        sample_steps=args.sample_steps,
        control_windows=args.control_windows,
    )
    report = evaluate_prior(prior, data, held, args.out, config)
    log.info("samples vs data: %s", report["samples_vs_data"])
    for name, m in report["control"].items():
        log.info(
            "%-26s visible RMSE controlled %.3f vs unconditioned %.3f",
            name,
            m["controlled"]["visible_rmse_normalised"],
            m["unconditioned"]["visible_rmse_normalised"],
        )
    for name, m in report["control_noise"].items():
        log.info(
            "%-26s root %.3f m, joint rotations %.2f deg",
            name,
            m["visible_root_position_m"],
            m["visible_joint_angle_deg"],
        )
    return 0
