#!/usr/bin/env bash
# Session 29, issue 17 req. 7: held-out action L1 (leevla_jax.evaluation.heldout) of the curve
# run's checkpoints (docs/s28_runs/curve.sh), policy EMA, on 50 fresh expert demos of the goal
# suite (5 per task, collection seed 1; the run trained on seed 0's), collected here once.
# The machine alone. Resumable: a finished step is skipped.
# Usage: docs/s29_runs/heldout.sh ROOT STEP...   e.g. docs/s29_runs/heldout.sh /tmp/s28 15000 24000
set -u
R=${1:?ROOT}; shift; W=$R/wt
cd $W && export PYTHONPATH=$W
# A rerun of the collection skips the task files already complete (exit 1 if one is not) and
# keeps the first run's summary.
summary=$R/heldout_collect.json; [ -f $summary ] && summary=$R/heldout_collect.rerun.json
python -m leevla_jax.data.collect --suite goal --episodes 5 --seed 1 --image-size 64 \
  --out $R/heldout --no-progress --summary-json $summary >> $R/heldout_collect.log 2>&1 \
  || { echo "held-out collection incomplete: $R/heldout_collect.log" >&2; exit 1; }
for s in "$@"; do
  out=$R/curve_${s}_ema.heldout.json
  [ -f $out ] && continue
  python -m leevla_jax.evaluation.heldout --checkpoint $R/curve_s0 --step $s --weights ema \
    --data $R/heldout/goal --out $out >> $R/curve_heldout.log 2>&1
done
