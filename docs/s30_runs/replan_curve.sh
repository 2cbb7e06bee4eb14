#!/usr/bin/env bash
# Session 30, issue 17 reqs. 4 and 7: req. 7's curve (docs/s28_runs/curve.sh, one 24,000-step
# cosine schedule, policy EMA) re-querying every 4 steps at the checkpoints session 29 evaluated
# only with whole chunks: the same 200 design-search episodes (goal, 20 per task, evaluation seed
# 100). 18,000 and 24,000 are in docs/s29_runs/results/. The machine alone; resumable.
# Usage: [RESULTS=DIR] docs/s30_runs/replan_curve.sh ROOT STEP...   (ROOT: curve.sh's, e.g. /tmp/s28)
set -u
R=${1:?ROOT}; shift; W=$R/wt; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
cd $W && export PYTHONPATH=$W
for step in "$@"; do
  name=curve_${step}_ema.replan4
  [ -f $results/$name.results.json ] && continue
  uptime > $results/$name.load_before.txt
  /usr/bin/time -v python eval.py --checkpoint $R/curve_s0 --step $step --weights ema --suite goal \
    --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/$name \
    --replan-every 4 > $results/$name.log 2>&1 \
    && cp $R/$name/results.json $results/$name.results.json
done
