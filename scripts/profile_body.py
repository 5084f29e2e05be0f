"""Where the joints-only forward+backward spends its time: torch.profiler's table.

    python scripts/profile_body.py [--device cuda] [--frames 1024] [--out FILE.txt]
"""
import argparse

import torch

from coin_warp.bench.body import _inputs
from coin_warp.body import BodyModel, load_body_data


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--frames", type=int, default=1024)
    parser.add_argument("--out", help="also write the table here")
    args = parser.parse_args()
    body = BodyModel(load_body_data(None), device=args.device)
    inputs = _inputs(args.frames, args.device)
    up = torch.randn(args.frames, 24, 3, device=args.device)

    def step():
        (body.joints(**inputs) * up).sum().backward()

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
    header = f"joints-only fwd+bwd, T={args.frames}, {args.device}, 20 steps\n"
    print(header + table)
    if args.out:
        with open(args.out, "w") as f:
            f.write(header + table)


if __name__ == "__main__":
    main()
