#!/usr/bin/env bash
# Session 30, issue 17 req. 4: the paired study of chunk execution on a 45-minute default's own
# checkpoint that docs/EVALUATION.md asked for: session 27's `python train.py --scale mini` run
# (training seed 1, 3,493 steps on this VM; docs/s26_runs/seeds.sh) on 500 more design-search
# episodes (goal, 50 per task, evaluation seed 101; seed 100's 200 are docs/s26_runs/infer.sh's),
# the whole chunk and re-querying every 4 steps, the machine alone; resumable.
# Usage: [RESULTS=DIR] docs/s30_runs/default_exec.sh RUN_DIR   (e.g. /tmp/s26/leevla_s1/runs/arm)
set -u
ckpt=${1:?RUN_DIR}; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
run() {  # NAME [eval.py flags]
  local name=default_s1_seed101.$1; shift
  [ -f $results/$name.results.json ] && return
  uptime > $results/$name.load_before.txt
  /usr/bin/time -v python eval.py --checkpoint "$ckpt" --suite goal --episodes 50 --seeds 1 \
    --first-seed 101 --videos 0 --no-progress --out "/tmp/s30/$name" "$@" \
    > $results/$name.log 2>&1 && cp "/tmp/s30/$name/results.json" $results/$name.results.json
}
run whole
run replan4 --replan-every 4
