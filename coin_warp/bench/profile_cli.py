"""``coin-warp profile fit OBS --out DIR``: where a fit's step spends its time (coin_warp.bench.profile_fit)."""

from __future__ import annotations


def register(sub) -> None:
    """Add ``profile`` and its ``fit`` subcommand."""
    parser = sub.add_parser("profile", help="profile a workload under torch.profiler: tables, a trace, a timeline")
    which = parser.add_subparsers(dest="workload", metavar="WORKLOAD")
    which.required = True
    p = which.add_parser(
        "fit", help="a few steps of a fit: DIR/kernels.md (per phase and kernel), DIR/trace.json, DIR/timeline.png"
    )
    p.add_argument("observations", help="an observations .npz (coin_warp.data.observations)")
    p.add_argument("--out", required=True, help="folder for kernels.md, trace.json and timeline.png")
    p.add_argument("--steps", type=int, default=5, help="steps the profiler records (default 5)")
    p.add_argument("--warmup", type=int, default=3, help="steps run first and not recorded (default 3)")
    p.add_argument(
        "--stage", type=int, default=3, choices=(1, 2, 3),
        help="the paper's stage whose step is profiled (default 3: every term, COIN-SDS and the cameras)",
    )  # fmt: skip
    p.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when present, else cpu")
    p.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="change one fit setting, as coin-warp fit --set does (e.g. sds.cuda_graphs=false; repeatable)",
    )  # fmt: skip

    def run(args) -> int:
        from coin_warp.bench.profile_fit import run as profile_run

        return profile_run(args)

    p.set_defaults(run=run)
