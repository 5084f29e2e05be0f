#!/usr/bin/env bash
# Two continuations of the shipped prior side by side on one GPU (the gpu-continue preset),
# A without and B with the foot-contact loss, each with its quality report; packs what comes
# back into OUT: each run's weights as 15 MiB parts (a/, b/) and one archive of the rest.
# Usage: bash scripts/gpu_train_prior_ab.sh OUT
set -uo pipefail
out=${1:-prior-ab}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
PRIOR_RUN_DIR=/tmp/prior-a bash scripts/gpu_train_prior.sh /tmp/pack-a --preset gpu-continue --set foot_contact_weight=0 > /tmp/run-a.log 2>&1 &
a=$!
PRIOR_RUN_DIR=/tmp/prior-b bash scripts/gpu_train_prior.sh /tmp/pack-b --preset gpu-continue > /tmp/run-b.log 2>&1 &
b=$!
wait $a; ra=$?
wait $b; rb=$?
echo "run a: $ra, run b: $rb"
for r in a b; do
  mkdir -p "$out/$r"
  mv /tmp/pack-$r/prior.safetensors.part-* "$out/$r/" 2>/dev/null
  cp /tmp/run-$r.log /tmp/pack-$r/run.log
done
tar czf "$out/rest.tgz" -C /tmp pack-a pack-b
for r in a b; do tail -3 /tmp/run-$r.log; grep -h "visible RMSE\|prior trained" /tmp/pack-$r/train.log | tail -8; done
