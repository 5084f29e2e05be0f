r"""What bf16 in COIN-SDS's denoiser (``--set sds.bf16=true``) changes: H~0, the fit's metrics, the time.

For each synthetic sequence (our own seeds, not the benchmark's) it takes the lifted motion's
windows, draws t and noise once, and denoises them twice with the shipped prior, in float32 and
with the denoiser's matrix products in bfloat16; it reports the difference of H~0 in the
normalised features and as world joints [mm]. It then fits the sequence both ways (same seed,
``--steps`` a stage) and reports both fits' metrics and wall times, and times the ten-step
denoising loop alone both ways (median of repeats; on CUDA the loop is graph-replayed).

    python scripts/bf16_study.py --device cuda --seeds 900-903 --frames 300 --steps 100 --out bf16-cuda.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METRICS = ("w_mpjpe_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "scale_error_percent", "camera_ate_mm")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    parser.add_argument("--seeds", default="900-901", help="sequence seeds, e.g. 900-903 or 900,905")
    parser.add_argument("--frames", type=int, default=160)
    parser.add_argument("--steps", type=int, default=30, help="Adam steps of every stage of the fits (0: no fits)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of the loop (median)")
    parser.add_argument("--out", required=True, help="the JSON of the figures")
    return parser.parse_args(argv)


def seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def world_joints(body, motion):
    """(B, window, 24, 3) joints of world SMPL windows (mean shape)."""
    import torch

    B, W = motion.transl.shape[:2]
    betas = torch.zeros(B * W, 10, device=motion.transl.device)
    joints = body.joints(betas, motion.global_orient.reshape(-1, 3), motion.body_pose.reshape(-1, 69),
                         motion.transl.reshape(-1, 3))  # fmt: skip
    return joints.reshape(B, W, 24, 3)


def loop_time(sds, inputs, device: str, repeats: int) -> float:
    """Median seconds of the ten-step denoising loop (after one untimed call)."""
    import torch

    def once():
        sds.pseudo_ground_truth(*inputs)
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    once()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        once()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def study_sequence(seed: int, args, body, prior, device: str) -> dict:
    import torch

    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.eval import evaluate
    from coin_warp.fit import init as fit_init
    from coin_warp.fit.config import FitConfig
    from coin_warp.fit.fitter import fit
    from coin_warp.fit.sds_term import SDSTerm
    from coin_warp.fit.windows import plan_windows
    from coin_warp.prior.sds import CoinSDS

    obs, truth = synthesize(SequenceSpec(seed=seed, num_frames=args.frames, num_points=3000), body=body)
    plan = plan_windows(obs.num_frames, prior.window, 16)
    confidence, mask = fit_init.evidence(obs, plan, device=device)
    motion = fit_init.lift(obs, body, device=device).motion()
    full, low = CoinSDS(prior), CoinSDS(prior, bf16=True)
    term = SDSTerm(full, plan, confidence, mask, generator=torch.Generator(device=device).manual_seed(seed))
    x = term.inputs(motion)
    inputs = (x.features, term.confidence, term.mask, x.steps, x.noise)
    a, b = full.pseudo_ground_truth(*inputs), low.pseudo_ground_truth(*inputs)
    with torch.no_grad():
        ja = world_joints(body, prior.decode_world(a, x.frame))
        jb = world_joints(body, prior.decode_world(b, x.frame))
    row = {
        "seed": seed, "frames": obs.num_frames, "windows": plan.num_windows,
        "pseudo_gt_feature_abs_diff_mean": float((a - b).abs().mean()),
        "pseudo_gt_feature_abs_diff_max": float((a - b).abs().max()),
        "pseudo_gt_feature_abs_mean": float(a.abs().mean()),
        "pseudo_gt_joint_diff_mm_mean": 1000 * float((ja - jb).norm(dim=-1).mean()),
        "pseudo_gt_joint_diff_mm_max": 1000 * float((ja - jb).norm(dim=-1).max()),
        "loop_s_float32": loop_time(full, inputs, device, args.repeats),
        "loop_s_bf16": loop_time(low, inputs, device, args.repeats),
    }  # fmt: skip
    if args.steps > 0:
        config = FitConfig(device=device, seed=seed).with_steps(args.steps)
        precisions = {"float32": False, "bf16": True}
        precisions = {name: replace(config, sds=replace(config.sds, bf16=on)) for name, on in precisions.items()}
        for name, cfg in precisions.items():
            start = time.perf_counter()
            result = fit(obs, cfg, prior=prior, body=body, progress=False)
            row[f"fit_s_{name}"] = round(time.perf_counter() - start, 2)
            metrics = evaluate(result, truth)
            row[f"fit_{name}"] = {k: metrics[k] for k in METRICS if k in metrics}
    return row


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from coin_warp.body import load_body_model
    from coin_warp.prior import load_default_prior
    from coin_warp.warp_runtime import resolve_device

    device = resolve_device(args.device)
    body, prior = load_body_model(device=device), load_default_prior(device=device)
    rows = []
    for seed in seeds(args.seeds):
        rows.append(study_sequence(seed, args, body, prior, device))
        print(json.dumps(rows[-1]), flush=True)
    from coin_warp.bench.common import device_name

    name = device_name(device)  # the GPU's name, or the CPU's model and cores
    report = {"what": "COIN-SDS's denoiser in bf16 against float32", "device": name, "torch": torch.__version__,
              "frames": args.frames, "steps_per_stage": args.steps, "rows": rows}  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
