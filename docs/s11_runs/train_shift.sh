#!/usr/bin/env bash
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/tmp/exp/s11
n=shift4_s0
[ -f $R/$n.trained ] || /usr/bin/time -v python train.py --scale mini --data /tmp/exp/data \
   --out $R/$n --steps 5000 --train.shift-pixels 4 --eval-episodes 0 --no-progress > $R/$n.train.log 2>&1 && touch $R/$n.trained
