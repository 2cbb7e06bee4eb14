#!/usr/bin/env bash
# Continuation of drive.sh (killed while oft_s0 trained): the OFT arm's second seed instead of
# LEEVLA's (LEEVLA's second replicate is session 9's Xeon run of the same default, evaluated on
# the same seed-0 initial states), so that both arms have two training runs.
set -u
cd /tmp/exp/code
export PYTHONPATH=/tmp/exp/code
R=/tmp/exp/req6
while kill -0 11677 2>/dev/null; do sleep 10; done
grep -q "trained 6500 steps" $R/oft_s0.train.log && touch $R/oft_s0.trained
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
evaluate oft_s0 & train oft_s1 1 6500 $OFT; wait
evaluate oft_s1
echo ALL DONE
