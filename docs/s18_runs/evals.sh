#!/usr/bin/env bash
# Session 18: the evaluations of the session's runs, one at a time, as their checkpoints appear
# (resumable: a finished evaluation is skipped). The 200 design-search episodes (goal, 20 per
# task, evaluation seed 100) and held-out L1 on the version-4 held-out demos, like
# docs/s16_runs/eval.sh; the curve run's checkpoints by step and weights.
# Sourced (session 19), it only defines `ev` and `wait_for`, with R from the environment.
set -u
R=${R:-/tmp/exp/s18}; H=/tmp/exp/heldout_h3/goal
ev() {  # worktree run step weights tag
  local W=$1 n=$2 s=$3 w=$4 tag=$5
  [ -f $R/$tag.evaluated ] && return
  ( cd $W && export PYTHONPATH=$W
    python -m leevla_jax.evaluation.heldout --checkpoint $R/$n --step $s --weights $w \
        --data $H --out $R/$tag.heldout.json > $R/$tag.heldout.log 2>&1
    /usr/bin/time -v python eval.py --checkpoint $R/$n --step $s --weights $w --suite goal \
        --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/$tag.eval \
        > $R/$tag.eval.log 2>&1 && touch $R/$tag.evaluated )
}
wait_for() { while [ ! -e "$1" ]; do sleep 30; done; sleep 20; }
[ "${BASH_SOURCE[0]}" = "$0" ] || return 0
wait_for $R/jm_s0.trained
ev /tmp/exp/wt18 jm_s0 5000 online jm_s0
for s in 6000 9000; do
  wait_for $R/curve_s0/checkpoints/$s
  ev /tmp/exp/wt17b curve_s0 $s ema curve_${s}_ema
done
wait_for $R/curve_s0.trained
ev /tmp/exp/wt17b curve_s0 12000 ema curve_12000_ema
ev /tmp/exp/wt17b curve_s0 12000 online curve_12000_online
