#!/bin/bash
# Session 21: the last part of issue 19 req. 2's gate for Newton in the scenes: the long suite's
# experts over 100 initial states (session 20 ran goal, spatial and object: 3,000 / 3,000). Four
# chunks of 25 keys, two processes at a time (one MJX rollout keeps about one core busy), each
# chunk's JSON written when it ends so that a cut-off run keeps the finished ones; merged at the end.
# Usage (in a checkout of the code under test): docs/s21_runs/experts_long.sh OUT_DIR
set -euo pipefail
out=${1:?OUT_DIR}
mkdir -p "$out"
for pair in "0 25" "50 75"; do
    for start in $pair; do
        python -m bench.experts --suites long --start "$start" --episodes 25 \
            --out "$out/experts_long_$start.json" > "$out/experts_long_$start.log" 2>&1 &
    done
    wait
done
python -m bench.experts --merge "$out"/experts_long_{0,25,50,75}.json --out "$out/experts_long.json"
