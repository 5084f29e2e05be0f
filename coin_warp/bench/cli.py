"""``coin-warp bench body|losses|sds|fit``: Warp kernels against their torch references.

``sds`` times COIN-SDS's loop as a CUDA graph against the eager loop; ``fit`` the whole fit of
synthetic videos against today's eager fitter.
"""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS = {
    "body": ("coin_warp.bench.body", "body model forward+backward: Warp vs smplx"),
    "losses": ("coin_warp.bench.losses", "loss kernels forward+backward: Warp vs torch references"),
    "sds": ("coin_warp.bench.sds", "COIN-SDS's denoising loop: CUDA-graph replay vs eager (CUDA only)"),
    "fit": ("coin_warp.bench.fit", "the whole fit of synthetic videos, end to end, fast vs today's eager fitter"),
}


def register(sub) -> None:
    """Add ``bench`` and its benchmarks to the ``coin-warp`` subcommands ``sub``."""
    parser = sub.add_parser("bench", help="benchmark kernels against their torch references")
    which = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK")
    which.required = True
    for name, (module, text) in BENCHMARKS.items():
        p = which.add_parser(name, help=text)
        every = "cuda when present, else cpu" if name == "fit" else "every device present"
        p.add_argument("--device", action="append", help=f"cpu and/or cuda (default: {every})")
        p.add_argument("--frames", type=int, action="append", help="frame counts T to measure (repeatable)")
        p.add_argument("--out", default=f"bench-results/{name}.json", help="JSON file to write")
        p.add_argument("--quick", action="store_true", help="small sizes only (a smoke run)")
        if name == "body":
            p.add_argument("--model", help="an SMPL model file or folder (default: the built-in body)")
        if name == "losses":
            p.add_argument(
                "--graphs",
                action="store_true",
                help="on CUDA also time the fused body terms (both sides) replayed as CUDA graphs",
            )
        if name == "fit":
            _fit_options(p)
        p.set_defaults(run=lambda args, module=module: importlib.import_module(module).run(args))


def _fit_options(p) -> None:
    """``bench fit``'s own options (its defaults: 160, 1000 and 10000 frames, the paper's 500 steps a stage)."""
    p.add_argument("--steps", type=int, help="Adam steps per stage (default: the paper's 500; --quick: 3)")
    p.add_argument(
        "--eager", action=argparse.BooleanOptionalAction, default=True,
        help="also fit each length with today's eager fitter (sync_every=1, COIN-SDS eager) for the ratios",
    )  # fmt: skip
    p.add_argument(
        "--eager-max-frames", type=int, default=1000, metavar="T",
        help="fit eagerly only lengths of at most T frames (default 1000)",
    )  # fmt: skip
    p.add_argument(
        "--breakdown-steps", type=int, default=20, metavar="N",
        help="steps per stage whose phases are timed (a block in the stage's middle; default 20)",
    )  # fmt: skip
    p.add_argument("--points", type=int, default=5000, help="scene points of the synthetic sequences (default 5000)")
    p.add_argument("--seed", type=int, default=0, help="the sequences' and the fits' seed (default 0)")
    p.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    p.add_argument("--threads", type=int, help="torch's CPU threads (default: torch's choice; named in the JSON)")
    p.add_argument(
        "--append", action="store_true",
        help="add these lengths to the record already in --out (same machine, versions and schedule)",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="change one fit setting of both runs, as coin-warp fit --set does (e.g. sds.ddim_steps=2; repeatable)",
    )  # fmt: skip
