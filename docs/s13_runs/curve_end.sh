#!/usr/bin/env bash
# Session 13: session 12's 12,000-step run (its end point, /work/runs/curve_s0) on the design
# search's 200 episodes (evaluation seed 100, 20 per task), online and EMA weights.
set -u
cd /tmp/exp/wt13
export PYTHONPATH=/tmp/exp/wt13
R=/tmp/exp/s13
for w in ema online; do
  [ -f $R/curve_$w.evaluated ] || { python eval.py --checkpoint /work/runs/curve_s0 --suite goal \
      --episodes 20 --seeds 1 --first-seed 100 --weights $w --videos 0 --no-progress \
      --out $R/curve_$w.eval > $R/curve_$w.eval.log 2>&1 && touch $R/curve_$w.evaluated; }
done
