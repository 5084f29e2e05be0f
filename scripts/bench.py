#!/usr/bin/env python
"""Run a coin-warp benchmark from a checkout: same as `coin-warp bench body|losses ...`.

python scripts/bench.py body --frames 1024 --out bench-results/body.json
"""

import sys

from coin_warp.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
