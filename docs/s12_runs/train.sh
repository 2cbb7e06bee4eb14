#!/usr/bin/env bash
# Session 12: the default with the policy EMA kept (decay 0.999), training seed $1.
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/tmp/exp/s12
n=ema_s$1
[ -f $R/$n.trained ] || /usr/bin/time -v python train.py --scale mini --data /tmp/exp/data \
   --out $R/$n --seed $1 --steps 5000 --eval-episodes 0 --no-progress \
   --train.policy-ema 0.999 > $R/$n.train.log 2>&1 && touch $R/$n.trained
