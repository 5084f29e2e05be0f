"""Training configuration of the prior, and its presets (tiny for tests, cpu, gpu)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from coin_warp.motion.canonical import HEADING_SOURCES
from coin_warp.prior.augment import AugmentationConfig
from coin_warp.prior.denoiser import DenoiserConfig
from coin_warp.validate import InputError


@dataclass
class TrainConfig:
    """Everything that decides a training run (saved as train_config.json beside the weights).

    Each phase stops at its step count or its wall-time budget, whichever comes first, so a
    run fits a fixed slot on a machine of unknown speed.
    """

    preset: str = "custom"
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    copied_blocks: int = 4  # the control branch's copy of the first blocks (paper: 4)
    diffusion_steps: int = 1000
    schedule_kind: str = "cosine"
    window: int = 128  # frames per training window (paper: 128)
    # Which heading of a training window faces +z ("first": its first frame's, which pins that
    # frame in the denoiser; "mean": the window's mean heading; coin_warp.motion.canonical).
    canonical_heading: str = "first"
    corpus_clips: int = 2000  # procedural corpus size when no clips are given
    corpus_frames: int = 300
    corpus_seed: int = 0
    val_fraction: float = 0.05  # clips held out for the validation loss
    batch_size: int = 256
    backbone_steps: int = 20000
    control_steps: int = 10000
    backbone_budget_s: float | None = None
    control_budget_s: float | None = None
    lr: float = 2e-4
    control_lr: float = 1e-4
    warmup_steps: int = 200
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    velocity_weight: float = 4.0  # weight of the x0 loss on frame-to-frame differences (against jitter)
    root_weight: float = 5.0  # loss weight of the 9 root dims (translation, orientation): they move every joint
    # The trajectory's horizontal dims spread ~2 m over a window, so a normalised error the
    # network makes on every dim (~0.05) is ~0.1 m there.  Two levers: cap their
    # normaliser std (the same normalised precision then means fewer metres) and weigh them more.
    max_transl_std: float | None = None  # [m] cap on the translation dims' normaliser std (None: as fitted)
    trajectory_weight: float = 1.0  # extra factor on the translation dims' loss weight (on top of root_weight)
    # MDM-style foot-contact loss (without it, feet labelled in contact slid 0.2 m/s in samples):
    # the predicted x0's contact joints, posed by forward kinematics, should not move between
    # two frames the data labels in contact.  0 turns it off.
    foot_contact_weight: float = 0.0
    # Start from a trained prior's weights and normaliser ("shipped": the package's weights;
    # else a folder written by train-prior) instead of a fresh network: both phases continue
    # training it, with new optimisers.  None: a fresh run.
    init_from: str | None = None
    ema_decay: float = 0.999  # backbone weights' moving average (0: none)
    control_ema_decay: float = 0.99  # the control branch's: short, as the branch learns fast late
    amp: bool = True  # bf16 autocast on CUDA (ignored on the CPU)
    log_every: int = 50
    eval_every: int = 500
    checkpoint_every: int = 2000
    seed: int = 0
    min_std: float = 0.02
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)

    def __post_init__(self) -> None:
        """Refuse settings no run can use, naming the field (before any data is built)."""

        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                raise InputError(f"train config: {name} expected {expected}, got {getattr(self, name)!r}")

        number = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
        for name in ("backbone_steps", "control_steps", "warmup_steps", "corpus_clips", "corpus_frames"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 0, name, "an integer >= 0")
        for name in ("batch_size", "diffusion_steps", "copied_blocks", "log_every", "eval_every", "checkpoint_every"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 1, name, "an integer >= 1")
        need(isinstance(self.window, int) and self.window >= 3, "window", "an integer >= 3 (frames)")
        need(self.canonical_heading in HEADING_SOURCES, "canonical_heading", f"one of {HEADING_SOURCES}")
        for name in ("backbone_budget_s", "control_budget_s", "max_transl_std"):
            value = getattr(self, name)
            need(value is None or (number(value) and value > 0), name, "a positive number or None")
        for name in ("lr", "control_lr", "grad_clip", "trajectory_weight", "root_weight", "min_std"):
            need(number(getattr(self, name)) and getattr(self, name) > 0, name, "a positive number")
        for name in ("weight_decay", "velocity_weight", "foot_contact_weight"):
            need(number(getattr(self, name)) and getattr(self, name) >= 0, name, "a number >= 0")
        for name in ("ema_decay", "control_ema_decay"):
            need(number(getattr(self, name)) and 0 <= getattr(self, name) < 1, name, "a number in [0, 1)")
        need(number(self.val_fraction) and 0 <= self.val_fraction < 1, "val_fraction", "a number in [0, 1)")
        need(
            self.init_from is None or (isinstance(self.init_from, str) and self.init_from != ""),
            "init_from",
            "'shipped', a trained prior's folder, or None",
        )

    def to_dict(self) -> dict:
        """The settings as a plain dict (nested configs as dicts)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        """The config of ``to_dict``'s dict.

        Read by coin_warp.config's strict loader: an unknown key or a wrong type is an InputError
        naming the key.
        """
        from coin_warp.config import from_data

        return from_data(cls, dict(values), "train config")


PRESETS = {
    # Seconds on a laptop CPU: for tests of the whole pipeline, not for use.
    "tiny": dict(
        denoiser=DenoiserConfig(width=32, layers=5, heads=2, ff_width=64, dropout=0.0),
        diffusion_steps=100, window=32, corpus_clips=8, corpus_frames=64, val_fraction=0.25,
        batch_size=8, backbone_steps=40, control_steps=20, lr=1e-3, control_lr=1e-3, warmup_steps=5,
        ema_decay=0.0, control_ema_decay=0.0, log_every=5, eval_every=20, checkpoint_every=20,
    ),
    # A few minutes on 2 CPU cores: an end-to-end check (sampling, quality script), not shipped.
    "cpu": dict(
        denoiser=DenoiserConfig(width=64, layers=5, heads=4, ff_width=128, dropout=0.0),
        corpus_clips=200, corpus_frames=240, batch_size=16, backbone_steps=3000, control_steps=4000,
        backbone_budget_s=120.0, control_budget_s=200.0, lr=1e-3, control_lr=5e-4, warmup_steps=100,
        ema_decay=0.99, log_every=20, eval_every=100, checkpoint_every=500,
    ),
    # The shipped prior: one H100, about 8 minutes in all (corpus and quality report included).
    "gpu": dict(
        denoiser=DenoiserConfig(width=256, layers=8, heads=4, ff_width=1024, dropout=0.1),
        corpus_clips=1500, corpus_frames=300, batch_size=256, backbone_steps=40000, control_steps=30000,
        backbone_budget_s=200.0, control_budget_s=220.0, lr=3e-4, control_lr=4e-4, warmup_steps=500, max_transl_std=0.5,
        ema_decay=0.999, log_every=50, eval_every=500, checkpoint_every=2000,
    ),
}  # fmt: skip
# The shipped prior's second stage: the gpu run above, continued on the GPU from its weights
# for one more run of a few minutes, with the foot-contact loss and a fresh batch stream.
PRESETS["gpu-continue"] = dict(
    PRESETS["gpu"], init_from="shipped", backbone_budget_s=170.0, control_budget_s=220.0, lr=1.5e-4,
    control_lr=2e-4, warmup_steps=200, foot_contact_weight=0.02, seed=1,
)  # fmt: skip
# Its third stage: the control branch alone, trained on for another slot against the
# continued backbone (which the second stage's 220 s of control training had not caught up
# with). Give the second stage's folder: --set init_from=DIR.
PRESETS["gpu-control"] = dict(
    PRESETS["gpu-continue"], backbone_steps=0, control_budget_s=420.0, control_lr=3e-4, seed=2,
)  # fmt: skip

# The shipped prior moved to the window's mean heading: the three stages above, continued from
# their weights (--set init_from=DIR, or "shipped" before it replaced them) for one run in which
# every training window faces +z with its mean heading instead of its first frame's.
PRESETS["gpu-mean-heading"] = dict(
    PRESETS["gpu-continue"], canonical_heading="mean", backbone_budget_s=200.0, control_budget_s=220.0, seed=3,
)  # fmt: skip


def preset(name: str, **overrides) -> TrainConfig:
    """The named preset, with keyword overrides (e.g. ``backbone_steps=10``)."""
    if name not in PRESETS:
        raise InputError(f"preset: expected one of {tuple(PRESETS)}, got {name!r}")
    values = {**PRESETS[name], **overrides, "preset": name}
    return TrainConfig(**values)
