"""Motion clips -> canonicalised fixed-length feature windows for the prior.

A ``FrameBank`` holds every frame of a corpus (resampled to 30 fps) on one device and cuts
windows from it on demand, each moved into its own canonical frame: training draws fresh
random windows every step (no window tensor of the whole corpus in memory), evaluation
takes evenly strided ones.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from coin_warp.body.skeleton import CONTACT_JOINTS, NUM_BODY_JOINTS
from coin_warp.motion.canonical import canonicalise_unchecked, check_heading_source
from coin_warp.motion.representation import MotionParams, pack_motion_unchecked
from coin_warp.validate import InputError

PRIOR_FPS = 30.0


class MotionClipLike(Protocol):
    """What a clip must offer (coin_warp.data's MotionClip, or an AMASS loader's clips).

    global_orient (T, 3), body_pose (T, 23, 3), transl (T, 3) [m, Y-up, ground y = 0],
    contacts (T, 4); fps.
    """

    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    contacts: np.ndarray
    fps: float


def resample_indices(num_frames: int, fps: float, target_fps: float = PRIOR_FPS) -> np.ndarray:
    """Nearest-frame indices that play a clip of ``num_frames`` at ``fps`` at ``target_fps``."""
    if fps <= 0:
        raise InputError(f"fps: expected a positive frame rate, got {fps}")
    times = np.arange(0.0, num_frames / fps - 1e-9, 1.0 / target_fps)
    return np.minimum(np.round(times * fps).astype(np.int64), num_frames - 1)


class FrameBank:
    """All frames of a set of clips, and the windows of ``length`` frames that fit in them.

    Clips shorter than ``length`` (after resampling to 30 fps) are left out: padding would
    teach the prior frozen motion.

    Args:
        clips: iterable of MotionClipLike.
        length: window length in frames (the prior's 128).
        device: where the frames live and windows are cut.
        heading_from: which heading of a window faces +z in its canonical frame ("first" or
            "mean": coin_warp.motion.canonical).
    """

    def __init__(
        self,
        clips: Iterable[MotionClipLike],
        length: int = 128,
        *,
        device="cpu",
        progress: bool = False,
        heading_from: str = "first",
    ):
        if length < 2:
            raise InputError(f"length: expected at least 2 frames, got {length}")
        self.length = length
        self.heading_from = check_heading_source(heading_from)
        parts = {"global_orient": [], "body_pose": [], "transl": [], "contacts": []}
        starts, offset, self.num_clips = [], 0, 0
        for i, clip in enumerate(tqdm(clips, desc="frames", unit="clip", disable=not progress)):
            idx = resample_indices(len(clip.transl), float(clip.fps))
            arrays = _clip_arrays(clip, i)
            if len(idx) < length:
                continue
            for key in parts:
                parts[key].append(arrays[key][idx])
            starts.append(offset + np.arange(len(idx) - length + 1))
            offset += len(idx)
            self.num_clips += 1
        if not starts:
            raise InputError(f"clips: expected at least one clip of >= {length} frames at {PRIOR_FPS:g} fps, got none")
        self.frames = {k: torch.as_tensor(np.concatenate(v)).to(device) for k, v in parts.items()}
        self.starts = torch.as_tensor(np.concatenate(starts)).to(device)  # (S,) valid window starts
        self.clip_of_start = torch.as_tensor(np.concatenate([np.full(len(s), c) for c, s in enumerate(starts)])).to(
            device
        )

    @property
    def num_frames(self) -> int:
        """Frames in the bank, all clips together."""
        return int(self.frames["transl"].shape[0])

    def windows(self, starts: torch.Tensor) -> torch.Tensor:
        """(W,) first-frame indices into the bank -> (W, length, FEATURE_DIM) canonical features."""
        frames = starts.to(self.starts.device)[:, None] + torch.arange(self.length, device=self.starts.device)
        # The frames were checked when the bank was built: no per-window checks (device syncs).
        go_c, transl_c, _ = canonicalise_unchecked(
            self.frames["global_orient"][frames], self.frames["transl"][frames], self.heading_from
        )
        motion = MotionParams(go_c, self.frames["body_pose"][frames], transl_c, self.frames["contacts"][frames])
        return pack_motion_unchecked(motion)

    def random_windows(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(batch, length, FEATURE_DIM) windows at uniformly drawn valid starts."""
        pick = torch.randint(len(self.starts), (batch,), generator=generator, device=self.starts.device)
        return self.windows(self.starts[pick])

    def strided_starts(self, stride: int) -> torch.Tensor:
        """Starts every ``stride`` frames within each clip (from each clip's first frame)."""
        if stride < 1:
            raise InputError(f"stride: expected >= 1, got {stride}")
        first = torch.ones_like(self.clip_of_start, dtype=torch.bool)
        first[1:] = self.clip_of_start[1:] != self.clip_of_start[:-1]
        clip_first = torch.cummax(torch.where(first, torch.arange(len(first), device=first.device), 0), 0).values
        keep = (torch.arange(len(first), device=first.device) - clip_first) % stride == 0
        return self.starts[keep]


def _clip_arrays(clip: MotionClipLike, index: int) -> dict[str, np.ndarray]:
    arrays = {
        "global_orient": np.asarray(clip.global_orient, dtype=np.float32),
        "body_pose": np.asarray(clip.body_pose, dtype=np.float32),
        "transl": np.asarray(clip.transl, dtype=np.float32),
        "contacts": np.asarray(clip.contacts, dtype=np.float32),
    }
    T = len(arrays["transl"])
    expected = {
        "global_orient": (T, 3),
        "body_pose": (T, NUM_BODY_JOINTS, 3),
        "transl": (T, 3),
        "contacts": (T, len(CONTACT_JOINTS)),
    }
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise InputError(f"clips[{index}].{key}: expected shape {shape}, got {arrays[key].shape}")
        if not np.isfinite(arrays[key]).all():
            raise InputError(f"clips[{index}].{key}: expected finite values")
    return arrays


def corpus_windows(clips: Iterable[MotionClipLike], length: int = 128, stride: int = 32) -> torch.Tensor:
    """(N, length, FEATURE_DIM) float32 windows every ``stride`` frames of every clip, on the CPU."""
    bank = FrameBank(clips, length)
    return bank.windows(bank.strided_starts(stride))
