#!/usr/bin/env bash
# Train the shipped prior on a GPU machine and pack what ships into OUT (default: prior-run):
# prior.json, train_log.json, loss_curves.png, quality/, and prior.safetensors split into
# 15 MiB parts with its sha256 (the device tool returns files of at most 16 MiB).
# Usage: bash scripts/gpu_train_prior.sh OUT [train-prior options]
# Unpack here: cat OUT/prior.safetensors.part-* > coin_warp/prior/weights/prior.safetensors
set -euo pipefail
out=${1:-prior-run}
shift || true
run=${PRIOR_RUN_DIR:-/tmp/coin-warp-prior-run}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
python3 scripts/train_prior.py --preset gpu --device cuda --out "$run" "$@" 2>&1 | tee "$out/train.log"
for f in prior.json train_log.json train_config.json loss_curves.png; do
    [ -f "$run/$f" ] && cp "$run/$f" "$out/"
done
[ -d "$run/quality" ] && cp -r "$run/quality" "$out/"
split -b 15M -d "$run/prior.safetensors" "$out/prior.safetensors.part-"
(cd "$run" && sha256sum prior.safetensors) > "$out/prior.safetensors.sha256"
ls -la "$out"
