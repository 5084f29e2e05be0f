#!/usr/bin/env bash
# Re-split the Warp wheel that ../shared/gpu/stage-warp.sh staged in .accel/{a,b,c} into four
# equal pieces .accel/s/{0,1,2,3}/piece: with the shipped prior the working tree is ~22 MB, and
# tree + one carried piece must stay under the device tool's 64 MiB per call.
#   run 1..3, carry [".accel/s/I"]: mkdir -p /tmp/accel && cp .accel/s/I/piece /tmp/accel/pI
#   run 4, carry [".accel/s/3", ".accel/py", ".gpu-cache"]:
#     cat /tmp/accel/p0 /tmp/accel/p1 /tmp/accel/p2 .accel/s/3/piece > /tmp/accel/$(cat .accel/s/NAME)
#     && python3 -m pip install -q --no-index --no-deps --target /tmp/site /tmp/accel/$(cat .accel/s/NAME) .accel/py/*.whl
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f .accel/c/NAME ] || bash ../shared/gpu/stage-warp.sh
mkdir -p .accel/s/0 .accel/s/1 .accel/s/2 .accel/s/3
cat .accel/a/part0 .accel/b/part1 .accel/c/part2 > .accel/s/wheel
split -n 4 -d .accel/s/wheel .accel/s/piece-
for i in 0 1 2 3; do mv ".accel/s/piece-0$i" ".accel/s/$i/piece"; done
rm .accel/s/wheel
cp .accel/c/NAME .accel/s/NAME
du -sh .accel/s/*
