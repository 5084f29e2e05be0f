#!/usr/bin/env bash
# Continuations of the shipped prior side by side on one GPU (the gpu-continue preset), each
# with its quality report: B as the preset, C as B with the control's translation noise at
# 0.02 m instead of the appendix's 0.1 m (a diagnostic, not for shipping), and with RUN_A=1
# also A, B without the foot-contact loss.  Packs what comes back into OUT: A's and B's weights
# as 15 MiB parts (a/, b/) and one archive of the rest.  Each run's log is written into OUT as
# it goes, so it comes back even from a run cut off at a time limit (two runs of 120 s + 160 s
# side by side on an H100 did not finish within 500 s).
# Usage: bash scripts/gpu_train_prior_ab.sh OUT [train-prior options for all three, e.g. shorter budgets]
set -uo pipefail
out=${1:-prior-ab}
shift || true
mkdir -p "$out"
export PYTHONUNBUFFERED=1
mkdir -p /tmp/pack-a
a=
if [ "${RUN_A:-0}" = 1 ]; then
  PRIOR_RUN_DIR=/tmp/prior-a bash scripts/gpu_train_prior.sh /tmp/pack-a --preset gpu-continue --set foot_contact_weight=0 "$@" > "$out/run-a.log" 2>&1 &
  a=$!
fi
PRIOR_RUN_DIR=/tmp/prior-b bash scripts/gpu_train_prior.sh /tmp/pack-b --preset gpu-continue "$@" > "$out/run-b.log" 2>&1 &
b=$!
PRIOR_RUN_DIR=/tmp/prior-c bash scripts/gpu_train_prior.sh /tmp/pack-c --preset gpu-continue --set augmentation.noise_transl=0.02 "$@" > "$out/run-c.log" 2>&1 &
c=$!
ra=skipped
[ -n "$a" ] && { wait $a; ra=$?; }
wait $b; rb=$?
wait $c; rc=$?
echo "run a: $ra, run b: $rb, run c: $rc"
rm -f /tmp/pack-c/prior.safetensors.part-*
cp "$out/run-c.log" /tmp/pack-c/run.log
for r in a b; do
  mkdir -p "$out/$r"
  mv /tmp/pack-$r/prior.safetensors.part-* "$out/$r/" 2>/dev/null
  cp "$out/run-$r.log" /tmp/pack-$r/run.log 2>/dev/null
done
tar czf "$out/rest.tgz" -C /tmp pack-a pack-b pack-c
for r in a b c; do tail -3 "$out/run-$r.log" 2>/dev/null; grep -h "visible RMSE\|prior trained\|control .*root" /tmp/pack-$r/train.log | tail -8; done
