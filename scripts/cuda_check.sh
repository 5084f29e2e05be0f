#!/usr/bin/env bash
# The CUDA half of coin-warp's checks, for a machine with a GPU: every CUDA test case (they
# skip on CPU-only machines) and the body, loss, COIN-SDS and fit benchmarks on the GPU, with logs and JSON
# written into the folder given (default: bench-results).  Usage: bash scripts/cuda_check.sh [OUT] [losses]
# "losses": only the loss kernels' part (their CUDA tests, the fit's, bench losses and a
# profile of each fused layout), when only a few minutes of the GPU are to be had.
set -uo pipefail
out=${1:-bench-results}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/coin-warp-warp-cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
if [ "${2:-}" = losses ]; then
  python3 -m pytest -q -k cuda -p no:cacheprovider tests/losses tests/kernels tests/fit 2>&1 | tee "$out/cuda-tests.log"
  tests=${PIPESTATUS[0]}
  python3 -m coin_warp.cli bench losses --device cuda --graphs --out "$out/losses-cuda.json" 2>&1 | tee "$out/bench-losses.log"
  for s in tiled per_lane; do
    python3 scripts/profile_body.py --case losses --strategy $s --device cuda --out "$out/profile-losses-$s.txt" > /dev/null 2>&1
  done
  exit "$tests"
fi
python3 -m pytest -q -k cuda -p no:cacheprovider 2>&1 | tee "$out/cuda-tests.log"
tests=${PIPESTATUS[0]}
python3 -m coin_warp.cli bench body --device cuda --out "$out/body-cuda.json" 2>&1 | tee "$out/bench-body.log"
python3 scripts/profile_body.py --device cuda --out "$out/profile-body.txt" > /dev/null 2>&1
python3 scripts/profile_body.py --case losses --device cuda --out "$out/profile-losses.txt" > /dev/null 2>&1
python3 -m coin_warp.cli bench losses --device cuda --graphs --out "$out/losses-cuda.json" 2>&1 | tee "$out/bench-losses.log"
python3 -m coin_warp.cli bench sds --device cuda --out "$out/sds-cuda.json" 2>&1 | tee "$out/bench-sds.log"
# the whole fit at 1,000 frames, its steps replayed as CUDA graphs, against the eager fitter
python3 -m coin_warp.cli bench fit --device cuda --frames 1000 --out "$out/fit-cuda.json" 2>&1 | tee "$out/bench-fit.log"
exit "$tests"
