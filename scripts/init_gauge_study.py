r"""How good is the initial gauge? The floor's (s, R0) against L_HSR's bound and the body's up axis.

For each synthetic sequence (seeds of your choosing: keep them away from the benchmark you
report), lifts the observations as the fitter does, with the floor (``init.ground``, the
default) and without it, and compares the initial scale and up axis with the ground truth.
No optimisation: a few seconds a sequence.

    python scripts/init_gauge_study.py --seeds 500-532 --frames 300 --out study/init_gauge.json
    python scripts/init_gauge_study.py --seeds 2100-2123 --frames 1800 --points 5000 \
        --cameras orbiting,tracking,handheld,fast --out study/init_gauge_long.json

Motion and camera kinds cycle with the seed (motion: seed mod 8, camera: seed // 2 mod the
number of camera kinds). The floor's scale is taken as the fitter takes it (from the first
``--ground-seconds``) and from every frame.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def _up_error_deg(variables, truth) -> float:
    import numpy as np

    up = variables.R0().detach().double().cpu().numpy().T @ [0.0, 1.0, 0.0]  # world up in SLAM axes
    true_up = truth.slam_rotation.T @ [0.0, 1.0, 0.0]
    return float(np.degrees(np.arccos(np.clip(up @ true_up, -1.0, 1.0))))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="500-532", help="e.g. 500-532 or 1,2,5")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--points", type=int, default=20000)
    parser.add_argument("--cameras", help="comma-separated camera kinds to cycle through (default: all)")
    parser.add_argument("--ground-seconds", type=float, default=None,
                        help="the floor's scale from the first S seconds (default: the fitter's init.ground_seconds)")
    parser.add_argument("--out", required=True, help="JSON file to write")
    args = parser.parse_args(argv)

    import numpy as np

    from coin_warp.body import load_body_model
    from coin_warp.data.synth.cameras import CAMERA_KINDS
    from coin_warp.data.synth.motions import MOTION_KINDS
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.fit import init as fit_init
    from coin_warp.fit.config import InitConfig

    cameras = args.cameras.split(",") if args.cameras else list(CAMERA_KINDS)
    unknown = sorted(set(cameras) - set(CAMERA_KINDS))
    if unknown:
        parser.error(f"--cameras: unknown kinds {unknown}; expected some of {', '.join(CAMERA_KINDS)}")
    seconds_window = InitConfig().ground_seconds if args.ground_seconds is None else args.ground_seconds
    body = load_body_model()
    rows = []
    print(f"{'seed':>5} {'motion':<12} {'camera':<9} {'s floor':>8} {'s all':>8} {'s HSR':>8} "
          f"{'s feet':>8} {'up floor':>9} {'up body':>8}")  # fmt: skip
    for seed in _seeds(args.seeds):
        motion = MOTION_KINDS[seed % len(MOTION_KINDS)]
        camera = cameras[(seed // 2) % len(cameras)]
        spec = SequenceSpec(seed=seed, motion=motion, camera=camera, num_frames=args.frames, num_points=args.points)
        obs, truth = synthesize(spec, body=body)
        start = time.time()
        floor = fit_init.lift(obs, body, ground_seconds=seconds_window)
        seconds = time.time() - start
        every = fit_init.lift(obs, body, ground_seconds=0, check_scene=False)
        without = fit_init.lift(obs, body, use_ground=False)
        feet = fit_init.lift(obs, body, use_ground=False, use_scene=False)
        row = dict(
            seed=seed, motion=motion, camera=camera, frames=args.frames, points=args.points,
            source=floor.scale_source, source_without_floor=without.scale_source,
            ground_seconds=seconds_window, scale_ratio_floor=float(floor.scale().detach()) / truth.slam_scale,
            scale_ratio_floor_every_frame=float(every.scale().detach()) / truth.slam_scale,
            scale_ratio_without_floor=float(without.scale().detach()) / truth.slam_scale,
            scale_ratio_feet=float(feet.scale().detach()) / truth.slam_scale,
            up_error_deg_floor=_up_error_deg(floor, truth), up_error_deg_body=_up_error_deg(without, truth),
            lift_seconds=round(seconds, 2),
        )  # fmt: skip
        rows.append(row)
        print(
            f"{seed:>5} {motion:<12} {camera:<9} {row['scale_ratio_floor']:>8.3f} "
            f"{row['scale_ratio_floor_every_frame']:>8.3f} "
            f"{row['scale_ratio_without_floor']:>8.3f} {row['scale_ratio_feet']:>8.3f} "
            f"{row['up_error_deg_floor']:>8.2f}°"
            f" {row['up_error_deg_body']:>7.2f}°",
            flush=True,
        )
    err = lambda key, rs: np.abs(np.array([r[key] for r in rs]) - 1.0)  # noqa: E731
    moving = [r for r in rows if r["camera"] != "static"]
    summary = {
        f"{name}_{which}": float(fn(err(key, rows)))
        for name, key in (("floor", "scale_ratio_floor"), ("floor_every_frame", "scale_ratio_floor_every_frame"),
                          ("without_floor", "scale_ratio_without_floor"), ("feet", "scale_ratio_feet"))
        for which, fn in (
            ("median_abs_scale_error", np.median), ("mean_abs_scale_error", np.mean), ("max_abs_scale_error", np.max)
        )
    }  # fmt: skip
    summary.update(
        moving_cameras=len(moving),
        moving_over_5pct_floor=int((err("scale_ratio_floor", moving) > 0.05).sum()) if moving else 0,
        moving_over_5pct_floor_every_frame=(
            int((err("scale_ratio_floor_every_frame", moving) > 0.05).sum()) if moving else 0),
        moving_over_5pct_without_floor=int((err("scale_ratio_without_floor", moving) > 0.05).sum()) if moving else 0,
        moving_over_5pct_feet=int((err("scale_ratio_feet", moving) > 0.05).sum()) if moving else 0,
        median_up_error_deg_floor=float(np.median([r["up_error_deg_floor"] for r in rows])),
        median_up_error_deg_body=float(np.median([r["up_error_deg_body"] for r in rows])),
    )
    print(json.dumps(summary, indent=1))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"summary": summary, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
