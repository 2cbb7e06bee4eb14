#!/usr/bin/env bash
# Session 19: the evaluations of the curve's continuation (docs/RESULTS.md "Session 19"), as its
# checkpoints appear (resumable: a finished evaluation is skipped). Session 18's `ev`: the 200
# design-search episodes (goal, 20 per task, evaluation seed 100) and held-out L1 on the
# version-4 held-out demos, for one checkpoint step and weight set.
set -u
R=/tmp/exp/s19; H=/tmp/exp/heldout_h3/goal; W=/tmp/exp/wt17b
ev() {  # run step weights tag
  local n=$1 s=$2 w=$3 tag=$4
  [ -f $R/$tag.evaluated ] && return
  ( cd $W && export PYTHONPATH=$W
    python -m leevla_jax.evaluation.heldout --checkpoint $R/$n --step $s --weights $w \
        --data $H --out $R/$tag.heldout.json > $R/$tag.heldout.log 2>&1
    /usr/bin/time -v python eval.py --checkpoint $R/$n --step $s --weights $w --suite goal \
        --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/$tag.eval \
        > $R/$tag.eval.log 2>&1 && touch $R/$tag.evaluated )
}
wait_for() { while [ ! -e "$1" ]; do sleep 30; done; sleep 20; }
wait_for $R/curve20_s0/checkpoints/16000
ev curve20_s0 16000 ema curve_16000_ema
wait_for $R/curve20_s0.trained
ev curve20_s0 20000 ema curve_20000_ema
ev curve20_s0 20000 online curve_20000_online
