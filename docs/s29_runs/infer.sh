#!/usr/bin/env bash
# Session 29, issue 17 req. 4 on req. 7's plateau: the curve run's 24,000-step EMA policy
# (docs/s28_runs/curve.sh) on the same 200 design-search episodes (goal, 20 per task, evaluation
# seed 100) with the inference options that helped session 27's 3,493-step default: re-query
# every 4 steps, and re-query every 2 with ACT's temporal ensembling (m = 0.1). The chunk executed
# whole is docs/s29_runs/results/curve_24000_ema.results.json. The machine alone; resumable.
# Usage: [RESULTS=DIR] docs/s29_runs/infer.sh ROOT   (ROOT: curve.sh's, e.g. /tmp/s28; DIR: where the
# logs and results.json go, default docs/s29_runs/results)
set -u
R=${1:?ROOT}; W=$R/wt; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
cd $W && export PYTHONPATH=$W
run() {  # NAME [eval.py flags]
  local name=$1; shift
  [ -f $results/curve_24000_ema.$name.results.json ] && return
  /usr/bin/time -v python eval.py --checkpoint $R/curve_s0 --step 24000 --weights ema --suite goal \
    --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/curve_24000_ema.$name \
    "$@" > $results/curve_24000_ema.$name.log 2>&1 \
    && cp $R/curve_24000_ema.$name/results.json $results/curve_24000_ema.$name.results.json
}
run replan4 --replan-every 4
run ensemble01 --replan-every 2 --temporal-ensemble 0.1
