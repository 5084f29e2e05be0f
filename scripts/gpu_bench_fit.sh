#!/usr/bin/env bash
# The fit benchmark on a GPU: `coin-warp bench fit` on CUDA at 160, 1000 and 10000 frames with the
# paper's 500 steps a stage (the eager fitter beside it up to 1000 frames), one length per command
# so that each stays short, all appended to one JSON; then `coin-warp profile fit` of the
# 1000-frame walk's stage-3 step.  Usage: bash scripts/gpu_bench_fit.sh OUT [STEPS] [FRAMES...]
# (default STEPS 500, FRAMES 160 1000 10000).  Needs the project and Warp installed on the machine.
set -euo pipefail
out=${1:-bench-fit-cuda}
steps=${2:-500}
shift $(( $# > 2 ? 2 : $# ))
frames=("$@")
[ ${#frames[@]} -gt 0 ] || frames=(160 1000 10000)
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
for T in "${frames[@]}"; do
  python3 -m coin_warp.cli bench fit --device cuda --frames "$T" --steps "$steps" --append \
    --out "$out/fit-cuda.json" 2>&1 | tee -a "$out/bench-fit.log"
done
work=${BENCH_FIT_DIR:-/tmp/coin-warp-bench-fit}
python3 -m coin_warp.cli synth --seed 0 --frames 1000 --points 5000 --no-picture --out "$work/seq1000" > /dev/null
python3 -m coin_warp.cli profile fit "$work/seq1000/observations.npz" --device cuda --out "$out/profile-1000" \
  --warmup 5 --steps 10 2>&1 | tail -40 | tee "$out/profile-fit.log"
