#!/usr/bin/env bash
# Issue 17 req. 6: LEEVLA (default) vs OFT baseline at the same training wall-clock, two seeds
# each; OFT gets 6,500 steps = 5,000 x 1.30 (bench_train_step medians, same run: 291 vs 223 ms).
# Resumable: each phase leaves a marker. Trains run one at a time; each eval overlaps the next train.
set -u
cd /tmp/exp/code
export PYTHONPATH=/tmp/exp/code
R=/tmp/exp/req6
train() { # name seed steps flags...
  local n=$1 s=$2 st=$3; shift 3
  [ -f $R/$n.trained ] && return 0
  /usr/bin/time -v python train.py --scale mini --data /tmp/exp/data --out $R/$n --seed $s --steps $st \
     --eval-episodes 0 --no-progress "$@" > $R/$n.train.log 2>&1 && touch $R/$n.trained
}
evaluate() { # name
  local n=$1
  [ -f $R/$n.evaluated ] && return 0
  [ -f $R/$n.trained ] || return 1
  python -m leevla_jax.evaluation.heldout --checkpoint $R/$n --data /tmp/exp/heldout/goal --out $R/$n.heldout.json > $R/$n.heldout.log 2>&1
  /usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal --episodes 50 --seeds 1 --videos 0 \
     --no-progress --out $R/$n.eval > $R/$n.eval.log 2>&1 && touch $R/$n.evaluated
}
OFT="--no-p2p --no-mc --no-dpp --no-sdg"
train leevla_s0 0 5000
evaluate leevla_s0 & train oft_s0 0 6500 $OFT; wait
evaluate oft_s0 & train leevla_s1 1 5000; wait
evaluate leevla_s1 & train oft_s1 1 6500 $OFT; wait
evaluate oft_s1
echo ALL DONE
