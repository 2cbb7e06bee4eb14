#!/bin/bash
# Session 20: req. 2's gate for Newton in the scenes (issue 19): every expert over 100 initial
# states. The goal suite in one process; the clutter scene's three suites in two processes (keys
# 0-49 and 50-99; one MJX rollout keeps about one core busy), merged with --merge.
# Usage (in a checkout of the code under test): docs/s20_runs/experts.sh OUT_DIR
set -euo pipefail
out=${1:?OUT_DIR}
mkdir -p "$out"
python -m bench.experts --suites goal --episodes 100 --out "$out/experts_goal.json" \
    > "$out/experts_goal.log" 2>&1
for start in 0 50; do
    python -m bench.experts --suites spatial,object,long --start $start --episodes 50 \
        --out "$out/experts_clutter_$start.json" > "$out/experts_clutter_$start.log" 2>&1 &
done
wait
python -m bench.experts --merge "$out"/experts_clutter_0.json "$out"/experts_clutter_50.json \
    --out "$out/experts_clutter.json"
