"""Windows of a long sequence for the prior: split T frames, batch them, blend them back.

COIN (appendix C) splits a video into windows of T = 128 frames with 16 overlapping frames.
A ``WindowPlan`` holds, for every window, the frame index of each of its slots:

- windows start every ``length - overlap`` frames; the last one is shifted back to end at
  frame T - 1, so it overlaps its neighbour by more than ``overlap`` frames instead of
  running past the end (no padding needed when T >= length);
- a sequence shorter than one window (T < length) gets a single window whose slots past the
  end repeat the last frame (``padded`` is True): the prior was trained on windows of
  exactly ``length`` frames, and a held last pose is the least surprising filler. Padded
  slots get zero blending weight, so they never leak back into the sequence.

``batch`` gathers (T, ...) -> (B, length, ...) by those indices (differentiable: a gradient
on a window reaches the frame it came from, summed over the windows sharing it), and
``blend`` takes (B, length, ...) back to (T, ...) with linear cross-fades over each overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coin_warp.motion.representation import MotionParams
from coin_warp.validate import InputError

WINDOW = 128  # the paper's window length [frames]
OVERLAP = 16  # the paper's overlap between neighbouring windows [frames]


@dataclass(frozen=True)
class WindowPlan:
    """How T frames are cut into windows.

    Attributes:
        num_frames: T.
        length: frames per window.
        overlap: the requested overlap between neighbours (the last window may overlap more).
        starts: first frame of each window (B,).
        padded: True when T < length and the one window repeats frame T - 1 at its end.
    """

    num_frames: int
    length: int
    overlap: int
    starts: tuple[int, ...]
    padded: bool

    def __post_init__(self) -> None:
        # The tables below on each device, built once: a fitting step gathers and blends every
        # step, and building them there from host numbers is a copy to the device each time,
        # which a captured CUDA graph cannot hold. Not a field (equality and hash ignore it).
        object.__setattr__(self, "_tables", {})

    @property
    def num_windows(self) -> int:
        """B, the number of windows."""
        return len(self.starts)

    def _table(self, name: str, device, dtype, build) -> torch.Tensor:
        """``build()`` (a CPU tensor) on ``device`` in ``dtype``, kept: callers must not write to it."""
        key = (name, torch.device("cpu" if device is None else device), dtype)
        table = self._tables.get(key)
        if table is None:
            table = self._tables[key] = build().to(device=key[1], dtype=dtype)
        return table

    def _slots(self) -> torch.Tensor:
        return torch.tensor(self.starts, dtype=torch.int64)[:, None] + torch.arange(self.length)

    def indices(self, device=None) -> torch.Tensor:
        """(B, length) int64 frame index of every window slot (clamped to T - 1 when padded); read-only."""
        return self._table("indices", device, torch.int64, lambda: self._slots().clamp(max=self.num_frames - 1))

    def slot_valid(self, device=None) -> torch.Tensor:
        """(B, length) bool: False on the padded slots (repeats of the last frame); read-only."""
        return self._table("slot_valid", device, torch.bool, lambda: self._slots() < self.num_frames)

    def weights(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """(B, length) blending weights: linear ramps over each overlap, 0 on padded slots; read-only.

        For every frame the weights of the windows holding it sum to 1.
        """
        return self._table("weights", device, dtype, self._weights)

    def prepare(self, device, dtype=torch.float32) -> None:
        """Build the gather and blend tables on ``device`` now (before any traced or captured step)."""
        self.indices(device), self.slot_valid(device), self.weights(device, dtype)

    def _weights(self) -> torch.Tensor:
        index = self.indices()
        raw = torch.ones(self.num_windows, self.length, dtype=torch.float64)
        for b in range(1, self.num_windows):
            # frames shared by window b - 1 and window b: cross-fade from the old to the new
            shared = self.starts[b - 1] + self.length - self.starts[b]
            ramp = (torch.arange(shared, dtype=torch.float64) + 1) / (shared + 1)  # (0, 1), exclusive
            raw[b, :shared] = ramp
            raw[b - 1, self.length - shared :] = 1 - ramp
        raw = raw * self.slot_valid()
        # Normalise per frame (exactly 1 already, up to rounding; padded repeats get 0).
        total = torch.zeros(self.num_frames, dtype=torch.float64).index_add_(0, index.reshape(-1), raw.reshape(-1))
        return raw / total[index]


def plan_windows(num_frames: int, length: int = WINDOW, overlap: int = OVERLAP) -> WindowPlan:
    """Cut ``num_frames`` frames into windows of ``length`` with ``overlap`` shared frames."""
    if num_frames < 1:
        raise InputError(f"num_frames: expected at least 1 frame, got {num_frames}")
    if length < 2:
        raise InputError(f"length: expected a window of at least 2 frames, got {length}")
    if not 0 <= overlap < length:
        raise InputError(f"overlap: expected 0 <= overlap < length ({length}), got {overlap}")
    if num_frames <= length:
        return WindowPlan(num_frames, length, overlap, (0,), padded=num_frames < length)
    stride = length - overlap
    starts = list(range(0, num_frames - length + 1, stride))
    if starts[-1] + length < num_frames:
        starts.append(num_frames - length)  # shifted back to end at the last frame
    return WindowPlan(num_frames, length, overlap, tuple(starts), padded=False)


def batch(plan: WindowPlan, values: torch.Tensor) -> torch.Tensor:
    """(T, ...) per-frame values -> (B, length, ...) windows (a differentiable gather)."""
    if values.shape[0] != plan.num_frames:
        raise InputError(f"values: expected {plan.num_frames} frames first, got shape {tuple(values.shape)}")
    return values[plan.indices(values.device)]


def blend(plan: WindowPlan, windows: torch.Tensor) -> torch.Tensor:
    """(B, length, ...) windows -> (T, ...) with linear cross-fades in the overlaps.

    Linear blending suits positions, contacts and features; for axis-angle rotations blend
    their matrices or 6D features instead (axis-angle vectors do not average).
    """
    expected = (plan.num_windows, plan.length)
    if tuple(windows.shape[:2]) != expected:
        raise InputError(f"windows: expected shape {expected + ('...',)}, got {tuple(windows.shape)}")
    w = plan.weights(windows.device, windows.dtype).reshape(expected + (1,) * (windows.ndim - 2))
    out = windows.new_zeros((plan.num_frames,) + tuple(windows.shape[2:]))
    return out.index_add_(0, plan.indices(windows.device).reshape(-1), (w * windows).flatten(0, 1))


def motion_windows(plan: WindowPlan, motion: MotionParams) -> MotionParams:
    """(T, ...) motion -> (B, length, ...) windows of every part (differentiable)."""
    parts = (motion.global_orient, motion.body_pose, motion.transl, motion.contacts)
    return MotionParams(*(batch(plan, x) for x in parts))
