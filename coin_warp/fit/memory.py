"""How much memory a fit needs, checked before it starts.

A fit that cannot fit on its device should be refused at once, naming the number of frames
and the estimate, not die at stage 2 (or at its first checkpoint) after minutes of work.
``estimate_fit_memory`` is a rough, documented model of the fit's peak, in bytes; it is meant
to catch sequences several times too long for a device, not to budget the last gigabyte.

The model (float32 numbers, 4 bytes; T frames, P scene points, B windows of the prior's
length L overlapping by ``overlap`` frames, as ``windows.plan_windows`` cuts them):

- variables: the per-frame parameters (global orient 3, body pose 69, translation 3, contact
  logits 4, camera corrections 6: 85 numbers), each with its gradient and Adam's two moments
  (x 4);
- observations on the device: 2D keypoints and confidences, the camera-space SMPL estimate
  and its confidences, the SLAM camera, the person box (~200 numbers a frame);
- one step's autograd graph of the body and the per-frame terms: the kinematic chain (24
  joints' rotations, transforms and positions, kept for the backward pass), the cameras,
  projections and residuals (``GRAPH_NUMBERS_PER_FRAME``);
- COIN-SDS's batch, all B windows at once: for each of the B (L + 1) tokens (frames plus
  the step token) the motion features with their autograd graph, the DDIM loop's buffers
  (H, H_t, x0, noise, S, M, M~), and one transformer block's live activations under no_grad
  (the residual stream, q/k/v, the attention scores of every head, the feed-forward hidden
  layer) plus the control branch's residuals kept for the backbone;
- L_HSR's visibility matrix: T x P bytes (bool), on the device and, on the CPU, again as
  the numpy matrix it is made from;
- a fixed part: the prior's and the body's weights and the kernels' workspace (``FIXED_BYTES``).

The sum is multiplied by ``HEADROOM`` for the allocator's fragmentation and the temporaries
the model leaves out. Before the headroom the model gives ~46 KB a frame; a CPU fit measured
~44 KB (docs/errors.md says how). GPU fits are not calibrated yet.
"""

from __future__ import annotations

import os

import torch

from coin_warp.validate import InputError

BYTES = 4  # float32
VARIABLE_NUMBERS_PER_FRAME = 85 * 4  # parameters, gradients, Adam's exp_avg and exp_avg_sq
OBSERVATION_NUMBERS_PER_FRAME = 200
GRAPH_NUMBERS_PER_FRAME = 4000
FEATURE_GRAPH_NUMBERS_PER_FEATURE = 8  # motion -> features: rotations, 6D, velocities, kept for backward
DDIM_BUFFERS = 8  # (B, L, F) tensors alive in COIN-SDS's loop
FIXED_BYTES = 256 * 2**20  # prior (~10 M parameters) and body weights, kernel workspace, torch's own
HEADROOM = 1.25


def estimate_fit_memory(
    num_frames: int,
    device: str | torch.device = "cpu",
    *,
    num_points: int = 0,
    window: int = 128,
    overlap: int = 16,
    feature_dim: int = 151,
    width: int = 256,
    heads: int = 4,
    ff_width: int = 1024,
    control_blocks: int = 4,
) -> int:
    """Estimated peak memory [bytes] of fitting ``num_frames`` frames on ``device``.

    The model is in the module doc; the defaults are the shipped prior's sizes.

    Args:
        num_frames: T, the observations' frames.
        device: where the fit runs; on ``cpu`` the host also holds the numpy copies.
        num_points: P, the scene points (0: no L_HSR).
        window, overlap: the prior's window length L and the fit's overlap [frames].
        feature_dim, width, heads, ff_width, control_blocks: the prior's denoiser sizes.
    """
    from coin_warp.fit.windows import plan_windows

    if num_frames < 1:
        raise InputError(f"num_frames: expected at least 1 frame, got {num_frames}")
    if num_points < 0:
        raise InputError(f"num_points: expected >= 0, got {num_points}")
    T = int(num_frames)
    windows = plan_windows(T, window, min(overlap, window - 1)).num_windows
    tokens = windows * (window + 1)
    per_frame = VARIABLE_NUMBERS_PER_FRAME + OBSERVATION_NUMBERS_PER_FRAME + GRAPH_NUMBERS_PER_FRAME
    per_token = (
        feature_dim * (FEATURE_GRAPH_NUMBERS_PER_FEATURE + DDIM_BUFFERS)  # features with their graph, DDIM buffers
        + width * (1 + 3 + 1 + control_blocks)  # residual stream, q/k/v, attention output, control residuals
        + heads * (window + 1)  # attention scores
        + ff_width  # feed-forward hidden layer
    )  # fmt: skip
    numbers = T * per_frame + tokens * per_token
    visibility = T * num_points * (2 if torch.device(device).type == "cpu" else 1)
    return int(HEADROOM * (numbers * BYTES + visibility) + FIXED_BYTES)


def available_memory(device: str | torch.device = "cpu") -> int | None:
    """Bytes free for a fit on ``device`` now, or None where it cannot be told.

    CUDA: the free memory torch reports (``torch.cuda.mem_get_info``). CPU: the kernel's
    MemAvailable (/proc/meminfo), capped by a cgroup (v2 or v1) memory limit where one applies,
    else the free physical pages (``os.sysconf``).
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return None
        free, _total = torch.cuda.mem_get_info(device)
        return int(free)
    candidates = [value for value in (_meminfo_available(), _cgroup_room()) if value is not None]
    if not candidates:
        try:
            candidates.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            return None
    return int(min(candidates))


def check_fit_memory(num_frames: int, device: str | torch.device = "cpu", **sizes) -> int:
    """Refuse a fit larger than the memory available on ``device``; returns its estimate [bytes].

    The estimate is ``estimate_fit_memory(num_frames, device, **sizes)``.

    Raises:
        InputError: naming the frame count, the estimate and what is available.
    """
    need = estimate_fit_memory(num_frames, device, **sizes)
    free = available_memory(device)
    if free is not None and need > free:
        raise InputError(
            f"observations: {num_frames} frames need about {_gib(need)} GiB to fit on {device} (estimated), "
            f"but {_gib(free)} GiB are available; fit a shorter sequence (cut the video into parts) "
            "or use a device with more memory"
        )
    return need


def check_batch_memory(fits: list[tuple[int, int]], device: str | torch.device = "cpu", **sizes) -> int:
    """Refuse a batch of fits (coin_warp.fit.batch) larger than ``device``'s memory; returns its estimate [bytes].

    ``fits``: (frames, scene points) of each. The batch holds every fit's variables, graph and
    COIN-SDS windows at once, with one prior and body: the sum of their estimates with the
    fixed part counted once.

    Raises:
        BatchTooLarge: naming the batch's size, the estimate and what is available.
    """
    if not fits:
        return 0
    each = [estimate_fit_memory(T, device, num_points=P, **sizes) for T, P in fits]
    need = int(sum(each) - (len(each) - 1) * FIXED_BYTES)
    free = available_memory(device)
    if free is not None and need > free:
        raise BatchTooLarge(
            f"batch: {len(fits)} fits of {sum(T for T, _ in fits)} frames in all need about {_gib(need)} GiB on "
            f"{device} (estimated), but {_gib(free)} GiB are available; fit fewer sequences at once (--batch)"
        )
    return need


class BatchTooLarge(InputError):
    """A batch of fits that the device's memory cannot hold at once (a smaller one may fit)."""


def prior_sizes(prior) -> dict:
    """The sizes of a MotionPrior that ``estimate_fit_memory`` takes.

    (window, feature_dim, width, heads, ff_width, control_blocks), for
    ``check_fit_memory(T, device, **prior_sizes(prior))``.
    """
    config = prior.denoiser.config
    control = prior.denoiser.control
    return {
        "window": int(prior.window), "feature_dim": int(config.feature_dim), "width": int(config.width),
        "heads": int(config.heads), "ff_width": int(config.ff_width),
        "control_blocks": 0 if control is None else int(control.copied_blocks),
    }  # fmt: skip


def _gib(n: int) -> str:
    return f"{n / 2**30:.1f}"


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_room() -> int | None:
    """A container's memory limit minus its use (cgroup v2, then v1), or None without a limit."""
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        try:
            with open(limit_file) as f:
                limit = f.read().strip()
            with open(usage_file) as f:
                usage = int(f.read().strip())
        except (OSError, ValueError):
            continue
        if limit == "max" or not limit.isdigit() or int(limit) >= 2**60:  # no limit (v1 says so with a huge number)
            return None
        return max(int(limit) - usage, 0)
    return None
