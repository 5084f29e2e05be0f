#!/usr/bin/env bash
# The 24-sequence benchmark's table on one machine, several fits at a time: writes the benchmark
# (scripts/make_benchmark.py) unless ROOT has it, runs `coin-warp eval` on SHARDS disjoint
# subsets of its sequences at once into the same OUT (each (method, sequence) fit has its own
# folder there, and finished fits are skipped), then one `coin-warp eval` over all of ROOT,
# which finds every fit done and writes the tables.  Rerunning resumes.
# BATCH > 1 makes each shard fit that many of its sequences at once (`eval --batch`). Each shard
# gets an equal share of the CPU's threads (a GPU fit's host work is one thread; more shards
# than cores only contend).
# PRIOR (optional): a trained prior's folder to fit with instead of the shipped one.
# EVAL_OPTIONS (environment, optional): more options for every `coin-warp eval`, e.g.
#   EVAL_OPTIONS="--set sds.bf16=false" (the denoiser in float32 on a GPU too).
# Usage: bash scripts/eval_benchmark_sharded.sh ROOT OUT METHODS STEPS SHARDS DEVICE [BATCH] [PRIOR]
#   e.g. bash scripts/eval_benchmark_sharded.sh bench eval-out init,no-prior,coin 200 4 cuda
#        bash scripts/eval_benchmark_sharded.sh bench eval-out coin,init 500 8 cuda 3
set -euo pipefail
root=$1 out=$2 methods=$3 steps=$4 shards=${5:-4} device=${6:-cuda} batch=${7:-1} prior=${8:-}
prior_option=(); [ -z "$prior" ] || prior_option=(--prior "$prior")
read -r -a extra <<< "${EVAL_OPTIONS:-}"
export PYTHONUNBUFFERED=1
threads=$(( $(nproc) / shards )); [ "$threads" -ge 1 ] || threads=1
[ -f "$root/manifest.json" ] || python3 scripts/make_benchmark.py --out "$root" --no-pictures > /dev/null
mkdir -p "$out/shards"
names=$(cd "$root" && ls -d */ | tr -d / | sort)
i=0
for name in $names; do
  k=$(( i % shards )); i=$(( i + 1 ))
  mkdir -p "$out/shards/$k/$name"  # a folder of links to the sequence's files (folder links are not searched)
  for f in "$(cd "$root" && pwd)/$name"/*; do ln -sfn "$f" "$out/shards/$k/$name/"; done
done
pids=()
for k in $(seq 0 $(( shards - 1 ))); do
  [ -d "$out/shards/$k" ] || continue
  OMP_NUM_THREADS=$threads python3 -m coin_warp.cli eval "$out/shards/$k" --methods "$methods" --out "$out" \
    --steps "$steps" --device "$device" --batch "$batch" "${prior_option[@]}" "${extra[@]}" --no-charts > "$out/shard-$k.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
[ $status -eq 0 ] || echo "a shard failed: see $out/shard-*.log (rerun to resume)" >&2
python3 -m coin_warp.cli eval "$root" --methods "$methods" --out "$out" --steps "$steps" --device "$device" \
  "${prior_option[@]}" "${extra[@]}" 2>&1 | tail -60
