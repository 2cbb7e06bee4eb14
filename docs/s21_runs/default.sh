#!/bin/bash
# Session 21: req. 5 of issue 17 with the time budget (config.BudgetConfig, `mini`: 45 min).
# A fresh clone of main runs the default (`python train.py --scale mini`: collection, the
# budget's probe, the planned steps, the final evaluation) under /usr/bin/time -v, then the
# LIBERO protocol on its checkpoint (1,500 episodes). vmstat logs CPU steal every 30 s.
# Usage: docs/s21_runs/default.sh REPO CLONE_DIR   (the machine alone; logs in CLONE_DIR)
set -euo pipefail
repo=${1:?REPO}
clone=${2:?CLONE_DIR}
git clone -q "$repo" "$clone"
cd "$clone"
git log -1 --format='%H %s' > commit.txt
stdbuf -oL vmstat -t 30 > vmstat.log &
vmstat_pid=$!
trap 'kill $vmstat_pid' EXIT
cat /proc/loadavg > load_before.txt
/usr/bin/time -v python train.py --scale mini --out runs/default --no-progress > train.log 2>&1
cat /proc/loadavg > load_after_train.txt
/usr/bin/time -v python eval.py --checkpoint runs/default --suite goal --episodes 50 --seeds 3 \
    --out runs/default/protocol --no-progress > protocol.log 2>&1
cat /proc/loadavg > load_after_protocol.txt
