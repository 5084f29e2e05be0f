r"""How well does the detector's root heading give a window's canonical heading? First frame against mean.

The prior's windows are canonicalised at a heading (``canonical_heading``: the window's first
frame, or the circular mean over the window). In the fit, that heading comes from the estimated
motion, which starts as the detector's. This measures, on synthetic sequences with ground truth
(a benchmark folder from ``scripts/make_benchmark.py``), the detector's heading error (its
camera-space root orientation mapped to the world by the true cameras, so that SLAM's errors are
left out) in the two canonical headings of every window the fitter lays out, its autocorrelation
over time, and what a local line fitted to the first K frames' headings would give frame 0.
No optimisation: a second a sequence.

    python scripts/make_benchmark.py --set dev --out dev --no-pictures
    python scripts/heading_error_study.py dev --out study/heading_error_dev.json

Frames where the detector turned the body about (heading error over 45 degrees, the simulated
detector's gross failures) are left out of the autocorrelation and the line fits.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

GROSS_DEG = 45.0
LAGS = (1, 2, 5, 10, 20, 40)
LINE_FRAMES = (1, 4, 8, 16, 32)


def _wrap(a):
    import numpy as np

    return (a + np.pi) % (2 * np.pi) - np.pi


def _circular_mean(a):
    """(T,) angles -> (mean angle, resultant length in [0, 1])."""
    import numpy as np

    s, c = np.sin(a).mean(), np.cos(a).mean()
    return float(np.arctan2(s, c)), float(np.hypot(s, c))


def world_headings(obs, truth):
    """(T,) true and detected root headings [rad], unwrapped, in the world frame."""
    import numpy as np
    import torch

    from coin_warp.geometry.rotations import axis_angle_to_matrix
    from coin_warp.motion.canonical import heading

    def yaw(matrices):
        return heading(torch.as_tensor(matrices, dtype=torch.float64)).numpy()

    true_rot = axis_angle_to_matrix(torch.as_tensor(truth.global_orient, dtype=torch.float64)).numpy()
    cam_rot = axis_angle_to_matrix(torch.as_tensor(obs.smpl_global_orient, dtype=torch.float64)).numpy()
    detected = truth.cam_to_world[:, :3, :3] @ cam_rot
    return np.unwrap(yaw(true_rot)), np.unwrap(yaw(detected))


def window_starts(frames: int, window: int, overlap: int) -> list[int]:
    """The first frame of each window the fitter lays out (coin_warp.fit.windows)."""
    from coin_warp.fit.windows import plan_windows

    return [int(s) for s in plan_windows(frames, window, overlap).starts]


def study_sequence(obs, truth, window: int, overlap: int) -> dict:
    """One sequence's per-window canonical-heading errors and its per-frame error series."""
    import numpy as np

    true_yaw, detected_yaw = world_headings(obs, truth)
    error = _wrap(detected_yaw - true_yaw)
    good = np.abs(error) < np.radians(GROSS_DEG)
    windows = []
    for start in window_starts(len(true_yaw), window, overlap):
        end = min(len(true_yaw), start + window)
        true_mean, resultant = _circular_mean(true_yaw[start:end])
        detected_mean, _ = _circular_mean(detected_yaw[start:end])
        windows.append({
            "start": start,
            "true_heading_resultant": round(resultant, 3),
            "first_frame_error_deg": round(float(np.degrees(abs(error[start]))), 2),
            "mean_heading_error_deg": round(float(np.degrees(abs(_wrap(detected_mean - true_mean)))), 2),
        })  # fmt: skip
    line_errors = {k: [] for k in LINE_FRAMES}
    for start in range(0, len(true_yaw) - max(LINE_FRAMES), 7):
        for k in LINE_FRAMES:
            if not good[start : start + k].all():
                continue
            ys = detected_yaw[start : start + k]
            estimate = ys[0] if k == 1 else np.polyval(np.polyfit(np.arange(k), ys, 1), 0.0)
            line_errors[k].append(float(np.degrees(abs(_wrap(estimate - true_yaw[start])))))
    return {"windows": windows, "error": np.where(good, error, np.nan), "line_errors": line_errors}


def autocorrelation(series: list, lag: int) -> float:
    """The error's autocorrelation at ``lag`` frames, pooled over sequences (each centred)."""
    import numpy as np

    a = np.concatenate([s[:-lag] - np.nanmean(s) for s in series if len(s) > lag])
    b = np.concatenate([s[lag:] - np.nanmean(s) for s in series if len(s) > lag])
    both = ~np.isnan(a) & ~np.isnan(b)
    return float(np.corrcoef(a[both], b[both])[0, 1])


def summary(values: list[float]) -> dict:
    """Median, mean, 90th percentile and worst of a list of errors [deg]."""
    import numpy as np

    v = np.asarray(values)
    return {
        "median": round(float(np.median(v)), 2),
        "mean": round(float(v.mean()), 2),
        "p90": round(float(np.percentile(v, 90)), 2),
        "worst": round(float(v.max()), 2),
        "n": int(v.size),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="a benchmark folder (one sequence folder with ground_truth.npz each)")
    parser.add_argument("--window", type=int, default=128, help="window length (the prior's)")
    parser.add_argument("--overlap", type=int, default=16, help="frames shared by neighbouring windows")
    parser.add_argument("--out", help="JSON file to write")
    args = parser.parse_args(argv)

    import numpy as np

    from coin_warp.atomic import write_json
    from coin_warp.run.dataset import load_sequence
    from coin_warp.validate import InputError

    folders = sorted(p.parent for p in Path(args.root).glob("*/observations.npz"))
    if not folders:
        raise SystemExit(f"root: expected sequence folders with observations.npz under {args.root}")
    sequences, series, first, mean, lines = {}, [], [], [], {k: [] for k in LINE_FRAMES}
    print(f"{'sequence':30s} {'start':>5s} {'R':>5s} {'first [deg]':>11s} {'mean [deg]':>10s}")
    for folder in folders:
        obs, truth = load_sequence(folder / "observations.npz")
        if truth is None:
            raise InputError(f"{folder}: expected ground_truth.npz beside observations.npz")
        result = study_sequence(obs, truth, args.window, args.overlap)
        sequences[folder.name] = result["windows"]
        series.append(result["error"])
        for k, v in result["line_errors"].items():
            lines[k] += v
        for w in result["windows"]:
            first.append(w["first_frame_error_deg"])
            mean.append(w["mean_heading_error_deg"])
            print(f"{folder.name[:30]:30s} {w['start']:5d} {w['true_heading_resultant']:5.2f} "
                  f"{w['first_frame_error_deg']:11.1f} {w['mean_heading_error_deg']:10.1f}")  # fmt: skip
    report = {
        "root": str(args.root), "window": args.window, "overlap": args.overlap,
        "canonical_heading_error_deg": {"first": summary(first), "mean": summary(mean)},
        "error_std_deg": round(float(np.degrees(np.nanstd(np.concatenate(series)))), 2),
        "autocorrelation": {str(lag): round(autocorrelation(series, lag), 3) for lag in LAGS},
        "frame0_from_a_line_over_k_frames_deg": {str(k): summary(v) for k, v in lines.items()},
        "sequences": sequences,
    }  # fmt: skip
    print("canonical heading error [deg], first frame:", report["canonical_heading_error_deg"]["first"])
    print("canonical heading error [deg], window mean:", report["canonical_heading_error_deg"]["mean"])
    print(f"per-frame error std {report['error_std_deg']} deg; autocorrelation by lag:", report["autocorrelation"])
    for k, v in report["frame0_from_a_line_over_k_frames_deg"].items():
        print(f"frame 0 from a line over the first {k:>2s} frames: median {v['median']} deg, p90 {v['p90']}")
    if args.out:
        print("wrote", write_json(args.out, report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
