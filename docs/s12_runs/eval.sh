#!/usr/bin/env bash
# Session 12: evaluate run $1 (under /tmp/exp/s12) with its EMA and its online weights:
# goal, 20 episodes per task, evaluation seed 100 (not a headline seed); held-out L1 of both.
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/tmp/exp/s12
n=$1
for w in ema online; do
  [ -f $R/$n.$w.heldout.json ] || python -m leevla_jax.evaluation.heldout --checkpoint $R/$n \
      --data /tmp/exp/heldout/goal --weights $w --out $R/$n.$w.heldout.json > $R/$n.$w.heldout.log 2>&1
  [ -f $R/$n.$w.evaluated ] || { /usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal \
      --episodes 20 --seeds 1 --first-seed 100 --weights $w --videos 1 --no-progress \
      --out $R/$n.eval_$w > $R/$n.eval_$w.log 2>&1 && touch $R/$n.$w.evaluated; }
done
