r"""How well does a fit recover the SLAM scale? Synthetic sequences x fit variants, in parallel.

Each job synthesises one sequence (seeds, motions and cameras of your choosing: keep them
away from the benchmark you report), optionally biases the initial scale (``--scale-bias
0.75`` starts every fit 25 % low, as real SLAM + HybrIK data was seen to), fits it with each
variant, and records the scale along the way and the metrics at the end.

    python scripts/scale_study.py --out study --seeds 101,102 --cameras tracking,handheld \
        --motions walk,run --variants camera,world --steps 300 --device cuda --jobs 8

Variants: "camera" / "world" (FitConfig.parametrization), "no-hsr" (the camera parametrisation
without L_HSR), "camera-front" (with L_HSR's mirror, coin_warp.fit.scene_front), or any
``KEY=VALUE`` override list joined by "+" (e.g. "parametrization=world+stages.0.terms.hsr=10").
Writes study/results.json and prints a table (scale error, W-MPJPE, WA-MPJPE per job).
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing as mp
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

VARIANTS = {
    "camera": ["parametrization=camera"],
    "world": ["parametrization=world"],
    "no-hsr": ["parametrization=camera", "method=coin-no-hsr"],
    # the camera parametrisation with L_HSR's mirror for seen points at weight 2 in every stage
    "camera-front": ["parametrization=camera"] + [f"stages.{i}.terms.hsr_front=2.0" for i in range(3)],
}


def _overrides(variant: str) -> tuple[list[str], str | None]:
    items = VARIANTS.get(variant, variant.split("+"))
    method = None
    rest = []
    for item in items:
        if item.startswith("method="):
            method = item.split("=", 1)[1]
        else:
            rest.append(item)
    return rest, method


def run_job(job: dict) -> dict:
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from coin_warp.body import load_body_model
    from coin_warp.config import apply_overrides, from_data, to_data
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.eval import evaluate
    from coin_warp.fit import fitter as F
    from coin_warp.fit import variables as fit_variables
    from coin_warp.fit.config import FitConfig
    from coin_warp.fit.methods import method_config
    from coin_warp.prior import load_default_prior

    device = job["device"]
    body = load_body_model(device=device)
    prior = load_default_prior(device=device)
    spec = SequenceSpec(
        seed=job["seed"], motion=job["motion"], camera=job["camera"], num_frames=job["frames"], num_points=job["points"]
    )
    obs, truth = synthesize(spec, body=load_body_model())
    overrides, method = _overrides(job["variant"])
    config = FitConfig.paper(steps=(job["steps"],) * 3, device=device, seed=0, checkpoint_every=0)
    if method:
        config = method_config(method, config)
    config = from_data(FitConfig, apply_overrides(to_data(config), overrides), "config")
    bias = job["scale_bias"]
    if bias != 1.0:  # start from a biased initial scale, whatever rule produced it
        original = fit_variables.FitVariables.__init__

        def biased(self, slam, values, **kw):
            values = dict(values)
            values["log_scale"] = values["log_scale"] + float(np.log(bias))
            original(self, slam, values, **kw)

        fit_variables.FitVariables.__init__ = biased
    scales = []
    start = time.time()
    result = F.fit(obs, config, prior=prior, body=body, progress=False, callback=lambda p: scales.append(None))
    seconds = time.time() - start
    row = {k: job[k] for k in ("seed", "motion", "camera", "variant", "scale_bias", "steps")}
    init = dict(joints=result.init["joints"], cam_to_world=result.init["cam_to_world"], scale=result.init["scale"])
    row.update(
        seconds=round(seconds, 1),
        true_scale=truth.slam_scale,
        init_scale=result.init["scale"],
        scale=result.scale,
        init=evaluate(init, truth),
        result=evaluate(result, truth),
    )
    row["stage_totals"] = {k: (v[0]["total"], v[-1]["total"]) for k, v in result.history.items() if v}
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", default="101,102")
    parser.add_argument("--motions", default="walk")
    parser.add_argument("--cameras", default="tracking,handheld")
    parser.add_argument("--variants", default="camera,world")
    parser.add_argument("--scale-bias", default="1.0", help="comma-separated factors on the initial scale")
    parser.add_argument("--steps", type=int, default=200, help="steps of each of the three stages")
    parser.add_argument("--frames", type=int, default=160)
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--jobs", type=int, default=1, help="fits run at once (processes)")
    args = parser.parse_args(argv)
    jobs = [
        dict(
            seed=int(seed),
            motion=motion,
            camera=camera,
            variant=variant,
            scale_bias=float(bias),
            steps=args.steps,
            frames=args.frames,
            points=args.points,
            device=args.device,
        )
        for seed, motion, camera, bias, variant in itertools.product(
            args.seeds.split(","),
            args.motions.split(","),
            args.cameras.split(","),
            args.scale_bias.split(","),
            args.variants.split(","),
        )
    ]
    os.makedirs(args.out, exist_ok=True)
    rows = []
    with mp.get_context("spawn").Pool(max(1, args.jobs)) as pool:
        for row in pool.imap_unordered(run_job, jobs):
            rows.append(row)
            print(
                f"{row['seed']:>5} {row['motion']:<8} {row['camera']:<9} {row['variant']:<24} bias "
                f"{row['scale_bias']:.2f}  "
                f"scale err {row['init']['scale_error_percent']:.1f} -> {row['result']['scale_error_percent']:.1f} %  "
                f"W-MPJPE {row['init']['w_mpjpe_mm']:.0f} -> {row['result']['w_mpjpe_mm']:.0f}  "
                f"WA {row['init']['wa_mpjpe_mm']:.0f} -> {row['result']['wa_mpjpe_mm']:.0f} mm  {row['seconds']:.0f} s",
                flush=True,
            )
            with open(os.path.join(args.out, "results.json"), "w") as f:
                json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
