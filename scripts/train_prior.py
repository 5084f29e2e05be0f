"""Train the shipped motion prior: ``python scripts/train_prior.py --preset gpu --out DIR``.

Thin over ``coin-warp train-prior`` (same arguments).  Then copy DIR/prior.safetensors,
prior.json, train_log.json and loss_curves.png into coin_warp/prior/weights/.
"""
import sys

from coin_warp.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-prior", *sys.argv[1:]]))
