"""Quality evidence of a trained prior: ``python scripts/prior_quality.py [--weights DIR] --out DIR``.

Thin over coin_warp.prior.quality (samples vs training data; controlled denoising).
"""

import sys

from coin_warp.prior.quality import main

if __name__ == "__main__":
    sys.exit(main())
