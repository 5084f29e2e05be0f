#!/usr/bin/env bash
# The fitter on a GPU: the 160-frame synthetic walk of docs/fit.md (seed 0, 5000 scene points)
# fitted with the paper's 500 Adam steps per stage on CUDA, timed, with its metrics against
# the ground truth; then the same fit with COIN-SDS's loop eager (--eager-sds), timed on the
# same machine (the CUDA graph's gain).  Usage: bash scripts/gpu_fit_check.sh OUT [STEPS]
# (COMPARE_EAGER=0 skips the eager fit).
# Needs the project and Warp installed on the machine.
set -euo pipefail
out=${1:-fit-cuda}
steps=${2:-500}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
work=${FIT_CHECK_DIR:-/tmp/coin-warp-fit-check}
mkdir -p "$work"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
python3 -m pytest -q -k cuda -p no:cacheprovider tests/fit 2>&1 | tail -5 | tee "$out/fit-tests.log"
python3 -m coin_warp.cli synth --seed 0 --frames 160 --points 5000 --out "$work/seq" > "$out/synth.log" 2>&1
start=$(date +%s.%N)
python3 -m coin_warp.cli fit "$work/seq/observations.npz" --out "$work/run" --steps "$steps" --device cuda \
  --truth "$work/seq/ground_truth.npz" 2>&1 | tr '\r' '\n' | grep -v '%|' > "$out/fit.log" || { tail -40 "$out/fit.log"; exit 1; }
end=$(date +%s.%N)
python3 -c "import sys; print(f'fit wall time: {float(sys.argv[2]) - float(sys.argv[1]):.1f} s')" "$start" "$end" | tee -a "$out/fit.log"
if [ "${COMPARE_EAGER:-1}" = 1 ]; then
  # The same fit with COIN-SDS's loop run eagerly, on the same machine: the CUDA graph's gain.
  start=$(date +%s.%N)
  python3 -m coin_warp.cli fit "$work/seq/observations.npz" --out "$work/run-eager" --steps "$steps" --device cuda \
    --truth "$work/seq/ground_truth.npz" --eager-sds 2>&1 | tr '\r' '\n' | grep -v '%|' > "$out/fit-eager.log" || { tail -40 "$out/fit-eager.log"; exit 1; }
  end=$(date +%s.%N)
  python3 -c "import sys; print(f'fit wall time, eager COIN-SDS loop: {float(sys.argv[2]) - float(sys.argv[1]):.1f} s')" "$start" "$end" | tee -a "$out/fit.log"
  cp "$work/run-eager/metrics.json" "$out/metrics-eager.json"
fi
cp "$work/run/metrics.json" "$out/metrics.json"
cp "$work/run/losses.png" "$out/" 2>/dev/null || true
tail -15 "$out/fit.log"
