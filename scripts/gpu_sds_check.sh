#!/usr/bin/env bash
# COIN-SDS's CUDA-graph replay on a GPU: its tests (graph against eager), `bench sds`, then
# the 500-step fit of scripts/gpu_fit_check.sh (timed) with the graphed loop.
# Usage: bash scripts/gpu_sds_check.sh OUT   (needs Warp on the machine, as gpu_fit_check.sh)
set -euo pipefail
out=${1:-sds-cuda}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
python3 -m pytest -q -p no:cacheprovider tests/test_cuda_graphs.py tests/prior/test_sds.py tests/bench/test_bench_sds.py 2>&1 | tail -4 | tee "$out/tests.log"
python3 -m coin_warp.cli bench sds --device cuda --out "$out/bench-sds.json" 2>&1 | tee "$out/bench-sds.log"
bash scripts/gpu_fit_check.sh "$out/fit"
