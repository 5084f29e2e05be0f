"""Where a hot-loop step spends its time: torch.profiler's table.

    python scripts/profile_body.py [--case joints|losses] [--device cuda] [--frames 1024] [--out FILE.txt]

joints: the body's joints-only forward+backward; losses: the four fused body loss terms.
"""
import argparse

import torch

from coin_warp.bench.body import _inputs
from coin_warp.bench.losses import body_problem
from coin_warp.kernels.body_losses import body_losses
from coin_warp.body import BodyModel, load_body_data


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--frames", type=int, default=1024)
    parser.add_argument("--out", help="also write the table here")
    parser.add_argument("--case", default="joints", choices=("joints", "losses"))
    args = parser.parse_args()
    if args.case == "joints":
        body = BodyModel(load_body_data(None), device=args.device)
        inputs = _inputs(args.frames, args.device)
        up = torch.randn(args.frames, 24, 3, device=args.device)

        def step():
            (body.joints(**inputs) * up).sum().backward()
    else:
        d = body_problem(args.frames, args.device)
        X, R, t = (d[k].clone().requires_grad_() for k in ("joints", "R", "t"))
        observed = [d[k] for k in ("K", "keypoints", "kp_conf", "joints3d", "j3d_conf", "contact")]

        def step():
            body_losses(X, R, t, *observed, check_values=False).sum().backward()

    for _ in range(5):
        step()
    activities = [torch.profiler.ProfilerActivity.CPU]
    if args.device.startswith("cuda"):
        activities.append(torch.profiler.ProfilerActivity.CUDA)
        torch.cuda.synchronize()
    with torch.profiler.profile(activities=activities) as prof:
        for _ in range(20):
            step()
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
    key = "self_cuda_time_total" if args.device.startswith("cuda") else "self_cpu_time_total"
    table = prof.key_averages().table(sort_by=key, row_limit=20)
    header = f"{args.case} fwd+bwd, T={args.frames}, {args.device}, 20 steps\n"
    print(header + table)
    if args.out:
        with open(args.out, "w") as f:
            f.write(header + table)


if __name__ == "__main__":
    main()
