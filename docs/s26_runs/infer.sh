#!/bin/bash
# Session 26, issue 17 req. 4 on the stride-2 default: the chunk execution options on the
# checkpoint of seeds.sh's LEEVLA run (training seed 1), each on the same design-search initial
# states (evaluation seed 100, which the headline does not use; EPISODES per task, default 20:
# sized for session 27's VM, which evaluates ~4x slower than session 25's), the machine alone:
# the whole chunk (the LIBERO / OFT protocol), ACT's temporal ensemble (m = 0.1, a query every
# 2 steps) and re-querying every 4 steps. Pair them with bench.compare_arms.
# Usage: docs/s26_runs/infer.sh   (from the repository root, after seeds.sh)
set -euo pipefail
ckpt=/tmp/s26/leevla_s1/runs/arm
results=$(pwd)/docs/s26_runs/results
run() {  # NAME [eval.py flags]
    local name=$1; shift
    /usr/bin/time -v python eval.py --checkpoint "$ckpt" --suite goal --episodes "${EPISODES:-20}" --seeds 1 \
        --first-seed 100 --videos 0 --no-progress --out "/tmp/s26/infer_$name" "$@" \
        > "$results/infer_$name.log" 2>&1
    cp "/tmp/s26/infer_$name/results.json" "$results/infer_$name.results.json"
}
run whole
run ensemble01 --replan-every 2 --temporal-ensemble 0.1
run replan4 --replan-every 4
