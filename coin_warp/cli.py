"""The ``coin-warp`` command.

Each area of the library registers its own subcommands (a ``register(subparsers)``
function in its ``cli`` module); this file only lists those modules and dispatches.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from coin_warp.validate import InputError

# Modules that add subcommands, in the order `coin-warp --help` lists them.
COMMAND_MODULES = (
    "coin_warp.demo",
    "coin_warp.body.cli",
    "coin_warp.bench.cli",
    "coin_warp.data.cli",
    "coin_warp.prior.cli",
    "coin_warp.fit.cli",
    "coin_warp.eval.cli",
    "coin_warp.export.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coin-warp",
        description="Global human and camera motion from video observations (COIN) on Warp kernels.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (InputError, FileNotFoundError) as err:
        # Bad input is the user's to fix: say what, not where in our code.
        print(f"coin-warp {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
