#!/bin/bash
# Session 22: one arm of issue 17 req. 6 at the 45-minute budget. A fresh clone of main runs
# `python train.py --scale mini [FLAGS]` (collection, the budget's probe, the planned steps, the
# final evaluation) under /usr/bin/time -v, then the LIBERO protocol on its checkpoint (1,500
# episodes), as docs/s21_runs/default.sh did for the default. vmstat logs CPU steal every 30 s.
# The logs, config.json and results.json files are copied to RESULTS_DIR/NAME.* as each ends.
# EVAL_SEEDS=N (default 3) sets the protocol's evaluation seeds, FIRST_SEED (default 0) the first
# (session 24: 100 for the design search, whose seeds the headline does not use).
# Usage: docs/s22_runs/arm.sh REPO CLONE_DIR RESULTS_DIR NAME [train.py flags]  (the machine alone)
#   e.g. docs/s22_runs/arm.sh /work/main /tmp/s22/oft docs/s22_runs/results oft \
#            --no-p2p --no-mc --no-dpp --no-sdg
set -euo pipefail
repo=${1:?REPO}
clone=${2:?CLONE_DIR}
results=$(realpath -m "${3:?RESULTS_DIR}")
name=${4:?NAME}
shift 4
mkdir -p "$results"
git clone -q "$repo" "$clone"
cd "$clone"
git log -1 --format='%H %s' > "$results/$name.commit.txt"
stdbuf -oL vmstat -t 30 > "$results/$name.vmstat.log" &
vmstat_pid=$!
trap 'kill $vmstat_pid' EXIT
cat /proc/loadavg > "$results/$name.load_before.txt"
/usr/bin/time -v python train.py --scale mini "$@" --out runs/arm --no-progress \
    > "$results/$name.train.log" 2>&1
cp runs/arm/config.json "$results/$name.config.json"
cp runs/arm/eval/results.json "$results/$name.final_eval_10x.results.json"
cat /proc/loadavg > "$results/$name.load_after_train.txt"
/usr/bin/time -v python eval.py --checkpoint runs/arm --suite goal --episodes 50 --seeds "${EVAL_SEEDS:-3}" \
    --first-seed "${FIRST_SEED:-0}" --out runs/arm/protocol --no-progress > "$results/$name.protocol.log" 2>&1
# Named as before for the headline's seeds; a design-search run says its first seed.
from=""; [ "${FIRST_SEED:-0}" != 0 ] && from="_from$FIRST_SEED"
cp runs/arm/protocol/results.json "$results/$name.protocol_50x${EVAL_SEEDS:-3}$from.results.json"
cat /proc/loadavg > "$results/$name.load_after_protocol.txt"
