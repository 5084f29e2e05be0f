r"""Where a hot-loop step spends its time: torch.profiler's table.

    python scripts/profile_body.py [--case joints|losses] [--strategy S] [--device cuda] \
        [--frames 1024] [--out FILE.txt]

joints: the body's joints-only forward+backward; losses: the four fused body loss terms (in
the thread layout --strategy names; default: the device's).  The table's GPU times are the
kernels'; below it, cProfile's view of the same steps' host (Python) time, the cost that
bounds an eager step on a GPU.
"""

import argparse
import cProfile
import io
import pstats

import torch

from coin_warp.bench.body import _inputs
from coin_warp.bench.losses import body_problem
from coin_warp.body import BodyModel, load_body_data
from coin_warp.kernels.body_losses import body_losses


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--frames", type=int, default=1024)
    parser.add_argument("--out", help="also write the table here")
    parser.add_argument("--case", default="joints", choices=("joints", "losses"))
    parser.add_argument("--strategy", help="the fused losses' thread layout (kernels.body_losses.STRATEGIES)")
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
            body_losses(X, R, t, *observed, check_values=False, strategy=args.strategy).sum().backward()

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
    header = f"{args.case} fwd+bwd, T={args.frames}, {args.device}, strategy {args.strategy or 'default'}, 20 steps\n"
    host = cProfile.Profile()
    host.enable()
    for _ in range(200):
        step()
    host.disable()
    if args.device.startswith("cuda"):
        torch.cuda.synchronize()
    text = io.StringIO()
    pstats.Stats(host, stream=text).sort_stats("tottime").print_stats(25)
    table = table + "\nhost time of 200 steps (cProfile, sorted by own time):\n" + text.getvalue()
    print(header + table)
    if args.out:
        with open(args.out, "w") as f:
            f.write(header + table)


if __name__ == "__main__":
    main()
