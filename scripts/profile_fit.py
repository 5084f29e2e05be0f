#!/usr/bin/env python
"""Profile a fit's step from a checkout: same as `coin-warp profile fit ...`.

python scripts/profile_fit.py seq/observations.npz --out profile --steps 5 --device cuda
"""

import sys

from coin_warp.cli import main

if __name__ == "__main__":
    sys.exit(main(["profile", "fit", *sys.argv[1:]]))
