"""Regenerate the synthetic benchmark (24 HCM-like sequences) or its tiny test set.

python scripts/make_benchmark.py --out benchmark/           # the full set, built-in body
python scripts/make_benchmark.py --out tiny/ --set tiny     # 8 x 60 frames
python scripts/make_benchmark.py --out dev/ --set dev       # 12 x 300-450 frames, own seeds, for tuning
"""

from __future__ import annotations

import argparse

from coin_warp.body import load_body_model
from coin_warp.data.synth.benchmark import write_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--set", default="full", choices=("full", "tiny", "dev"))
    parser.add_argument("--body", help="SMPL model file or folder (default: the built-in body)")
    parser.add_argument("--only", nargs="*", help="write only these sequence names (or prefixes)")
    parser.add_argument("--no-pictures", action="store_true")
    args = parser.parse_args()
    manifest = write_benchmark(
        args.out, args.set, body=load_body_model(args.body), pictures=not args.no_pictures, only=args.only
    )
    print(f"manifest: {manifest}")


if __name__ == "__main__":
    main()
