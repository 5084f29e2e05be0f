"""The motion prior as one object: controlled denoiser + schedule + normalisation + layout.

``MotionPrior`` is what the fitter and COIN-SDS hold.  It turns SMPL motion into the
network's normalised features and back (through coin_warp.motion), so callers never touch
feature layouts; ``save_prior`` / ``load_prior`` write and read it as ``prior.safetensors``
(weights + normalisation statistics) and ``prior.json`` (everything needed to rebuild it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from coin_warp.motion.canonical import (
    CanonicalFrame,
    canonical_frame,
    canonicalise,
    check_heading_source,
    to_frame,
    uncanonicalise,
)
from coin_warp.motion.layout import FEATURE_DIM
from coin_warp.motion.normalize import FeatureNormalizer
from coin_warp.motion.representation import MotionParams, pack_motion, unpack_motion
from coin_warp.prior.control import ControlBranch, ControlledDenoiser
from coin_warp.prior.denoiser import DenoiserConfig, MotionDenoiser
from coin_warp.prior.schedule import NoiseSchedule
from coin_warp.validate import InputError

WEIGHTS_FILE = "prior.safetensors"
CONFIG_FILE = "prior.json"
FORMAT_VERSION = 1
DEFAULT_WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class MotionPrior(torch.nn.Module):
    """The pre-trained motion diffusion prior with its ControlNet-style control branch.

    Args:
        denoiser: backbone (+ control branch, or None for a backbone-only prior).
        normalizer: feature statistics the network was trained with.
        schedule: the noise schedule it was trained with.
        window: frames per window the network was trained on (128).
        canonical_heading: which heading of a window its canonical frame faces +z with, as in
            training ("first": the first frame's, "mean": the window's mean; coin_warp.motion.canonical).
        info: free-form metadata saved in prior.json (training summary ...).
    """

    def __init__(
        self,
        denoiser: ControlledDenoiser,
        normalizer: FeatureNormalizer,
        schedule: NoiseSchedule,
        window: int = 128,
        info: dict | None = None,
        canonical_heading: str = "first",
    ) -> None:
        super().__init__()
        self.denoiser = denoiser
        self.normalizer = normalizer
        self.schedule = schedule
        self.window = window
        self.canonical_heading = check_heading_source(canonical_heading, "canonical_heading")
        self.info = dict(info or {})

    @property
    def device(self) -> torch.device:
        """The device the denoiser's parameters are on."""
        return next(self.denoiser.parameters()).device

    @property
    def has_control(self) -> bool:
        """Whether the denoiser has a control branch."""
        return self.denoiser.control is not None

    def encode(self, motion: MotionParams, *, finite: bool = True) -> torch.Tensor:
        """SMPL motion (canonical frame) -> (..., T, F) normalised features on the prior's device.

        ``finite=False`` skips the NaN/inf scans (device syncs), as ``pack_motion`` says.
        """
        return self.normalizer.normalize(pack_motion(motion, finite=finite).to(self.device))

    def decode(self, features: torch.Tensor, *, finite: bool = True) -> MotionParams:
        """(..., T, F) normalised features -> SMPL motion (canonical frame); ``finite`` as in ``encode``."""
        return unpack_motion(self.normalizer.denormalize(features), finite=finite)

    def encode_world(
        self,
        motion: MotionParams,
        *,
        detach_frame: bool = False,
        frame: CanonicalFrame | None = None,
        finite: bool = True,
    ) -> tuple[torch.Tensor, CanonicalFrame]:
        """World-frame windows (..., T, ...) -> their normalised canonical features and canonical frames.

        The frames are the ones to come back with; the features are differentiable in the motion.

        ``detach_frame``: the frames are constants (taken from the detached motion), so a
        feature's gradient reaches only its own frame. ``frame``: use these frames instead.
        ``finite``: as in ``encode``.
        """
        if frame is None and not detach_frame:
            go_c, transl_c, frame = canonicalise(motion.global_orient, motion.transl, self.canonical_heading)
        else:
            if frame is None:
                frame = canonical_frame(
                    motion.global_orient.detach(), motion.transl.detach(), self.canonical_heading
                )
            go_c, transl_c = to_frame(motion.global_orient, motion.transl, frame)
        return self.encode(MotionParams(go_c, motion.body_pose, transl_c, motion.contacts), finite=finite), frame

    def decode_world(self, features: torch.Tensor, frame: CanonicalFrame, *, finite: bool = True) -> MotionParams:
        """The inverse of ``encode_world``."""
        motion = self.decode(features, finite=finite)
        # the frame may come from windows on another device than the prior's features
        frame = CanonicalFrame(frame.yaw.to(features.device), frame.origin.to(features.device))
        go, transl = uncanonicalise(motion.global_orient, motion.transl, frame)
        return MotionParams(go, motion.body_pose, transl, motion.contacts)


WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def save_prior(prior: MotionPrior, directory: str | os.PathLike, *, weights_dtype: str = "float32") -> Path:
    """Write prior.safetensors + prior.json into ``directory``; returns the directory.

    ``weights_dtype="float16"`` stores the network's weights at half size (the shipped prior:
    its predictions move by ~1e-3 relative, far below its own error); they load as float32.
    The normalisation statistics always stay float32.
    """
    if weights_dtype not in WEIGHT_DTYPES:
        raise InputError(f"weights_dtype: expected one of {tuple(WEIGHT_DTYPES)}, got {weights_dtype!r}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    dtype = WEIGHT_DTYPES[weights_dtype]
    tensors = {
        f"denoiser.{k}": (v.detach().to(dtype) if v.is_floating_point() else v.detach()).cpu().contiguous()
        for k, v in prior.denoiser.state_dict().items()
    }
    tensors.update({f"normalizer.{k}": v.cpu().contiguous() for k, v in prior.normalizer.tensors().items()})
    save_file(tensors, str(directory / WEIGHTS_FILE))
    config = {
        "format_version": FORMAT_VERSION,
        "feature_dim": FEATURE_DIM,
        "window": prior.window,
        "canonical_heading": prior.canonical_heading,
        "denoiser": prior.denoiser.config.to_dict(),
        "control": None if prior.denoiser.control is None else {"copied_blocks": prior.denoiser.control.copied_blocks},
        "schedule": {"num_steps": prior.schedule.num_steps, "kind": prior.schedule.kind},
        "weights_dtype": weights_dtype,
        "info": prior.info,
    }
    (directory / CONFIG_FILE).write_text(json.dumps(config, indent=2))
    return directory


def build_denoiser(config: dict) -> ControlledDenoiser:
    """A freshly initialised ControlledDenoiser of the shape prior.json describes."""
    backbone = MotionDenoiser(DenoiserConfig(**config["denoiser"]))
    control = None if config.get("control") is None else ControlBranch(backbone, **config["control"])
    return ControlledDenoiser(backbone, control)


def load_prior(directory: str | os.PathLike, *, device="cpu") -> MotionPrior:
    """Read a prior written by ``save_prior`` (eval mode, on ``device``)."""
    directory = Path(directory)
    weights, config_path = directory / WEIGHTS_FILE, directory / CONFIG_FILE
    for path in (weights, config_path):
        if not path.is_file():
            raise FileNotFoundError(
                f"motion prior: {path} is missing (expected {WEIGHTS_FILE} and {CONFIG_FILE} in {directory})"
            )
    config = json.loads(config_path.read_text())
    if config.get("format_version") != FORMAT_VERSION or config.get("feature_dim") != FEATURE_DIM:
        raise InputError(
            f"{config_path}: expected format_version {FORMAT_VERSION} and feature_dim {FEATURE_DIM}, "
            f"got {config.get('format_version')} and {config.get('feature_dim')}"
        )
    tensors = load_file(str(weights))
    denoiser = build_denoiser(config)
    denoiser.load_state_dict({k[len("denoiser.") :]: v for k, v in tensors.items() if k.startswith("denoiser.")})
    normalizer = FeatureNormalizer(tensors["normalizer.mean"], tensors["normalizer.std"])
    schedule = NoiseSchedule(**config["schedule"])
    # Priors written before the choice existed were all trained in the first frame's heading.
    heading_from = config.get("canonical_heading", "first")
    check_heading_source(heading_from, f"{config_path}: canonical_heading")
    prior = MotionPrior(
        denoiser, normalizer, schedule, window=config["window"], info=config.get("info"), canonical_heading=heading_from
    )
    # A loaded prior is used, not trained: no parameter needs gradients (COIN-SDS's
    # gradients flow to the motion, never into the network).
    return prior.to(device).eval().requires_grad_(False)


def load_default_prior(*, device="cpu") -> MotionPrior:
    """The prior shipped inside the package (coin_warp/prior/weights/).

    It was trained on a GPU on the procedural motion corpus.
    """
    if not (DEFAULT_WEIGHTS_DIR / WEIGHTS_FILE).is_file():
        raise FileNotFoundError(
            f"motion prior: the shipped weights are missing from {DEFAULT_WEIGHTS_DIR}; train them with "
            f"`coin-warp train-prior --preset gpu --out DIR` and copy DIR/{WEIGHTS_FILE} and DIR/{CONFIG_FILE} there, "
            f"or pass a trained prior's folder explicitly"
        )
    return load_prior(DEFAULT_WEIGHTS_DIR, device=device)
