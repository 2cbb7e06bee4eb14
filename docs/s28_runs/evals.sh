#!/usr/bin/env bash
# Session 28, issue 17 req. 7: the curve run's checkpoints (docs/s28_runs/curve.sh) on the 200
# design-search episodes (goal, 20 per task, evaluation seed 100: not the headline's seeds),
# with the policy EMA's weights, one at a time, each as soon as its checkpoint exists (beside the
# training: success does not depend on the pace; the curve's minutes are steps x the pace the
# run had alone). Resumable: a finished evaluation is skipped.
# Usage: docs/s28_runs/evals.sh ROOT STEP...   e.g. docs/s28_runs/evals.sh /tmp/s28 4000 8000
set -u
R=${1:?ROOT}; shift; W=$R/wt
cd $W && export PYTHONPATH=$W
for s in "$@"; do
  tag=curve_${s}_ema
  [ -f $R/$tag.evaluated ] && continue
  while [ ! -e $R/curve_s0/checkpoints/$s ]; do sleep 30; done; sleep 30  # orbax: renamed when complete
  cat /proc/loadavg > $R/$tag.load_before.txt
  /usr/bin/time -v python eval.py --checkpoint $R/curve_s0 --step $s --weights ema --suite goal \
      --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/$tag.eval \
      > $R/$tag.eval.log 2>&1 && touch $R/$tag.evaluated
done
