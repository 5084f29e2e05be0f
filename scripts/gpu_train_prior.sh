#!/usr/bin/env bash
# Train the shipped prior on a GPU machine and pack what ships into OUT (default: prior-run):
# prior.json, loss_curves.png, extra.tgz (train_log.json, train_config.json, quality/), and
# prior.safetensors (weights at half size, as shipped) split into 15 MiB parts with its sha256,
# so that a machine that hands back only a few small files can return it.
# Usage: bash scripts/gpu_train_prior.sh OUT [train-prior options]
# Unpack here: cat OUT/prior.safetensors.part-* > coin_warp/prior/weights/prior.safetensors
set -euo pipefail
out=${1:-prior-run}
shift || true
run=${PRIOR_RUN_DIR:-/tmp/coin-warp-prior-run}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
python3 scripts/train_prior.py --preset gpu --device cuda --out "$run" "$@" 2>&1 | tee "$out/train.log"
python3 -c "import sys; from coin_warp.prior.model import load_prior, save_prior; save_prior(load_prior(sys.argv[1]), sys.argv[2], weights_dtype='float16')" "$run" "$run/ship"
cp "$run/ship/prior.json" "$out/"
cp "$run/loss_curves.png" "$out/"
split -b 15M -d "$run/ship/prior.safetensors" "$out/prior.safetensors.part-"
(cd "$run/ship" && sha256sum prior.safetensors) > "$out/prior.safetensors.sha256"
# the rest travel as one archive (few files to copy back)
(cd "$run" && tar czf "$out/extra.tgz" train_config.json train_log.json quality)
ls -la "$out"
