"""``coin-warp bench sds``: COIN-SDS's denoising loop as a CUDA graph against the eager loop.

The same loop, with the shipped prior, replayed as a CUDA graph and run eagerly (its ten
controlled DDIM steps are the fitter's largest cost on a GPU, and nearly all of it is
kernel-launch overhead on the host).

Cases per window count B (the fitter's windows of 128 frames, 16 shared, for a sequence of T frames):
``pseudo_gt`` (the loop alone) and ``coin_sds call`` (the whole loss: draws of t and noise on
the CPU, the loop, the weighted residual). CUDA graphs exist only on CUDA: on the CPU nothing
is timed.
"""

from __future__ import annotations

import torch

from coin_warp.bench.common import BenchReport, BenchRow, median_time, wanted_devices
from coin_warp.fit.windows import plan_windows
from coin_warp.motion.layout import FEATURE_DIM
from coin_warp.prior.sds import CoinSDS

REFERENCE = "the same loop run eagerly (cuda_graphs=False)"


def windows_for(frames: int, window: int = 128) -> int:
    """Windows the fitter cuts ``frames`` frames into (``fit.windows.plan_windows``, 16 shared)."""
    return len(plan_windows(frames, window).starts)


def _cases(prior, windows: int, device: str):
    g = torch.Generator().manual_seed(0)
    shape = (windows, prior.window, FEATURE_DIM)
    H = torch.randn(shape, generator=g).to(device)
    S = torch.rand(shape, generator=g).to(device)
    M = (torch.rand(shape, generator=g) > 0.3).float().to(device)
    graphed, eager = CoinSDS(prior), CoinSDS(prior, cuda_graphs=False)
    t_steps = graphed.sample_times(windows, torch.Generator().manual_seed(1))[1]
    noise = torch.randn(shape, generator=g).to(device)

    def loop(sds):
        return lambda: sds.pseudo_ground_truth(H, S, M, t_steps, noise)

    def call(sds):
        draws = torch.Generator().manual_seed(2)
        return lambda: sds(H, S, M, generator=draws, check_values=False)

    yield "pseudo_gt (10 DDIM steps)", loop(graphed), loop(eager)
    yield "coin_sds call", call(graphed), call(eager)


def run(args) -> int:
    """Time both cases per window count on CUDA; print the table and write the JSON (nothing on the CPU)."""
    from coin_warp.prior import load_default_prior

    quick = bool(getattr(args, "quick", False))
    frame_counts = args.frames or ([160] if quick else [160, 1024, 4096])
    timing = dict(warmup=1, repeats=3, max_seconds=2.0) if quick else dict(warmup=3, repeats=9, max_seconds=10.0)
    report = BenchReport("sds")
    report.header()
    for device in wanted_devices(args):
        if not device.startswith("cuda"):
            print(f"{device}: CUDA graphs replay only on CUDA; the CPU runs the eager loop (nothing to compare)")
            continue
        prior = load_default_prior(device=device)
        for frames in frame_counts:
            windows = windows_for(frames, prior.window)
            for name, ours, reference in _cases(prior, windows, device):
                report.add(
                    BenchRow(
                        name,
                        device,
                        dict(T=frames, windows=windows),
                        median_time(ours, device, **timing),
                        median_time(reference, device, **timing),
                        REFERENCE,
                    )
                )
    report.write_json(args.out)
    return 0
