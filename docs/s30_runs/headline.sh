#!/usr/bin/env bash
# Session 30, issue 17 req. 5 on this VM: the headline protocol (goal, 50 episodes per task,
# evaluation seeds 0-2: 1,500 episodes) of the 45-minute default's own checkpoint, with the
# chunk execution `mini` now evaluates with (re-query every 4 steps, docs/EVALUATION.md): the
# checkpoint of session 27's `python train.py --scale mini` on a fresh clone (training seed 1,
# 3,493 steps, 40:44 end to end; docs/s26_runs/seeds.sh). Its config.json predates
# eval.replan_every, so the flag is given. The machine alone; resumable.
# Usage: [RESULTS=DIR] docs/s30_runs/headline.sh RUN_DIR   (e.g. /tmp/s26/leevla_s1/runs/arm)
set -u
ckpt=${1:?RUN_DIR}; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
name=default_s1.headline_replan4
[ -f $results/$name.results.json ] && exit 0
uptime > $results/$name.load_before.txt
/usr/bin/time -v python eval.py --checkpoint "$ckpt" --suite goal --episodes 50 --seeds 3 \
  --videos 0 --no-progress --out "/tmp/s30/$name" --replan-every 4 \
  > $results/$name.log 2>&1 && cp "/tmp/s30/$name/results.json" $results/$name.results.json
