"""Train the shipped motion prior and write its quality report.

    python scripts/train_prior.py --preset gpu --out DIR [train-prior options] [--no-quality]

Thin over ``coin-warp train-prior`` (same options), then ``scripts/prior_quality.py`` on the
result into DIR/quality/ (on the same device).  To ship: copy DIR/prior.safetensors,
prior.json, train_log.json, loss_curves.png and DIR/quality/ into coin_warp/prior/weights/.
"""

import argparse
import os
import sys
import time

from coin_warp.prior import cli
from coin_warp.prior.quality import main as quality_main


def train(argv: list[str]) -> int:
    # Only the prior's own subcommand: training must not depend on other areas' CLI modules.
    parser = argparse.ArgumentParser(prog="train_prior.py")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train-prior", *argv])
    return int(args.run(args) or 0)


def run(argv: list[str]) -> int:
    quality = "--no-quality" not in argv
    argv = [a for a in argv if a != "--no-quality"]
    start = time.perf_counter()
    status = train(argv)
    if status or not quality:
        return status
    out = argv[argv.index("--out") + 1]
    extra = ["--device", argv[argv.index("--device") + 1]] if "--device" in argv else []
    status = quality_main(["--weights", out, "--out", os.path.join(out, "quality"), *extra])
    print(f"train_prior.py: training and quality report in {time.perf_counter() - start:.1f} s")
    return status


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
