r"""How far off is the lifted person's depth? The detector's, and after the depth from the 2D keypoints.

For each synthetic sequence of your choosing (keep them away from the benchmark you report),
the pelvis depth in the true cameras against three estimates: the simulated detector's, the
per-frame depth that fits the 2D keypoints (``fit.depth.depth_factors``; unsolved frames left
out of its figures, and counted) and the smoothed one the lift uses (``smoothed_factors``).
No optimisation: a few seconds a sequence.

    python scripts/depth_study.py --cases 3033:run:panning,913:glide:panning --frames 450 \
        --out study/depth.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def relative_errors(obs, truth, body) -> dict:
    """|depth / true depth - 1| of the three estimates over the valid frames, and the frames solved."""
    import numpy as np
    import torch

    from coin_warp.fit.depth import depth_factors, smoothed_factors
    from coin_warp.fit.init import KeypointMap, estimated_pose

    valid = np.asarray(obs.valid, dtype=bool)
    with torch.no_grad():
        joints, keypoints = KeypointMap(obs.keypoints_2d_format, body).joints_and_keypoints(body, *estimated_pose(obs))
    pelvis, keypoints = joints[:, 0].double().numpy(), keypoints.double().numpy()
    factors = depth_factors(keypoints, pelvis, obs.keypoints_2d, obs.keypoints_2d_conf, obs.intrinsics, valid)
    smoothed = smoothed_factors(pelvis, factors, valid)
    R, c = truth.cam_to_world[:, :3, :3], truth.cam_to_world[:, :3, 3]
    true_depth = np.einsum("tji,tj->ti", R, truth.joints[:, 0] - c)[:, 2]
    solved = valid & np.isfinite(factors)

    def summary(depth, frames):
        err = np.abs(depth[frames] / true_depth[frames] - 1.0)
        if not len(err):
            return None
        return {"median": float(np.median(err)), "mean": float(err.mean()), "p90": float(np.quantile(err, 0.9))}

    return {
        "true_depth_m": [float(true_depth[valid].min()), float(true_depth[valid].max())],
        "detector": summary(pelvis[:, 2], valid),
        "per_frame": summary(np.where(solved, factors, 1.0) * pelvis[:, 2], solved),
        "lift": summary(smoothed * pelvis[:, 2], valid),
        "frames_valid": int(valid.sum()),
        "frames_solved": int(solved.sum()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", required=True, help="SEED:MOTION:CAMERA,... e.g. 3033:run:panning")
    parser.add_argument("--frames", type=int, default=450)
    parser.add_argument("--points", type=int, default=0, help="scene points (none are needed here)")
    parser.add_argument("--out", required=True, help="JSON file to write")
    args = parser.parse_args(argv)

    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.validate import InputError

    body = load_body_model()
    rows = []
    for case in args.cases.split(","):
        parts = case.split(":")
        if len(parts) != 3 or not parts[0].isdigit():
            raise InputError(f"--cases: expected SEED:MOTION:CAMERA items, got {case!r}")
        seed, motion, camera = int(parts[0]), parts[1], parts[2]
        spec = SequenceSpec(seed=seed, motion=motion, camera=camera, num_frames=args.frames, num_points=args.points)
        obs, truth = synthesize(spec, body=body)
        row = {"seed": seed, "motion": motion, "camera": camera, "frames": args.frames,
               **relative_errors(obs, truth, body)}  # fmt: skip
        rows.append(row)
        shown = lambda s: "-" if s is None else f"{s['median']:.3f} / {s['mean']:.3f} / {s['p90']:.3f}"  # noqa: E731
        lo, hi = row["true_depth_m"]
        print(f"{seed:>5} {motion:<12} {camera:<9} {lo:5.1f}-{hi:5.1f} m  |error| median / mean / p90: detector "
              f"{shown(row['detector'])}, lift {shown(row['lift'])}; solved {row['frames_solved']} of "
              f"{row['frames_valid']}", flush=True)  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
