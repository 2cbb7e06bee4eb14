#!/usr/bin/env bash
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/tmp/exp/s11
n=leevla_s1
[ -f $R/$n.trained ] || /usr/bin/time -v python train.py --scale mini --data /tmp/exp/data \
   --out $R/$n --seed 1 --steps 5000 --eval-episodes 0 --no-progress > $R/$n.train.log 2>&1 && touch $R/$n.trained
