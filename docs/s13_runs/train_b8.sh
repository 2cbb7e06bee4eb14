#!/usr/bin/env bash
# Session 13, issue 17 req. 3 (batch size): the default at batch 8, the same training wall-clock
# as the default's 5,000 steps at batch 16: bench_train_step (same run, the machine alone) times
# B=8 at 141/145 ms and B=16 at 283/268/293 ms, i.e. the same samples/s, so 10,000 steps; the
# warmup keeps its 800 samples (100 steps); peak lr unchanged (3e-4). Resumable.
set -u
cd /tmp/exp/wt13
export PYTHONPATH=/tmp/exp/wt13
R=/tmp/exp/s13; n=b8_s0
if [ -f $R/$n/config.json ]; then
  python train.py --resume $R/$n --no-progress >> $R/$n.train.log 2>&1 && touch $R/$n.trained
else
  python train.py --scale mini --data /tmp/exp/data --out $R/$n --seed 0 --batch-size 8 \
     --steps 10000 --train.warmup-steps 100 --save-every 2000 \
     --eval-episodes 0 --no-progress > $R/$n.train.log 2>&1 && touch $R/$n.trained
fi
