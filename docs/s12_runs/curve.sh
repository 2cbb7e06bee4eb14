#!/usr/bin/env bash
# Session 12, issue 17 req. 7: the default configuration trained 2.4x the default's steps in one
# cosine schedule, the policy EMA kept (evaluation-only: the online trajectory is the default's) (resumable: rerun this script; train.py --resume continues from the newest
# checkpoint).
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/work/runs
n=curve_s0
if [ -f $R/$n/config.json ]; then
  python train.py --resume $R/$n --no-progress >> $R/$n.train.log 2>&1 && touch $R/$n.trained
else
  python train.py --scale mini --data /tmp/exp/data --out $R/$n --seed 0 --steps 12000 \
     --save-every 3000 --train.keep-checkpoints 7 --train.policy-ema 0.999 --eval-episodes 0 --no-progress \
     > $R/$n.train.log 2>&1 && touch $R/$n.trained
fi
