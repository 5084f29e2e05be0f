"""``coin-warp bench body|losses|sds``: Warp kernels against their torch references.

``sds`` times COIN-SDS's loop as a CUDA graph against the eager loop.
"""

from __future__ import annotations

import importlib

BENCHMARKS = {
    "body": ("coin_warp.bench.body", "body model forward+backward: Warp vs smplx"),
    "losses": ("coin_warp.bench.losses", "loss kernels forward+backward: Warp vs torch references"),
    "sds": ("coin_warp.bench.sds", "COIN-SDS's denoising loop: CUDA-graph replay vs eager (CUDA only)"),
}


def register(sub) -> None:
    """Add ``bench`` and its benchmarks to the ``coin-warp`` subcommands ``sub``."""
    parser = sub.add_parser("bench", help="benchmark kernels against their torch references")
    which = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK")
    which.required = True
    for name, (module, text) in BENCHMARKS.items():
        p = which.add_parser(name, help=text)
        p.add_argument("--device", action="append", help="cpu and/or cuda (default: every device present)")
        p.add_argument("--frames", type=int, action="append", help="frame counts T to measure")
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
        p.set_defaults(run=lambda args, module=module: importlib.import_module(module).run(args))
