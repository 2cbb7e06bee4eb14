#!/usr/bin/env bash
# Session 12: held-out L1 of the curve run's checkpoints as they appear (EMA and online), then
# the final checkpoint's closed-loop success on evaluation seed 100 (online weights, 200 episodes).
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/work/runs; n=curve_s0; O=/tmp/exp/s12/curve
mkdir -p $O
for s in 3000 6000 9000 12000; do
  while [ ! -d $R/$n/checkpoints/$s ]; do sleep 30; done
  sleep 10
  for w in ema online; do
    [ -f $O/heldout_${s}_$w.json ] || nice python -m leevla_jax.evaluation.heldout --checkpoint $R/$n \
        --step $s --data /tmp/exp/heldout/goal --weights $w --out $O/heldout_${s}_$w.json > $O/heldout_${s}_$w.log 2>&1
  done
done
while [ ! -f $R/$n.trained ]; do sleep 30; done
# online: 200 episodes (the curve's point); the EMA by its held-out L1 only (time)
for w in online; do
  e=20; [ $w = ema ] && e=10
  [ -f $O/eval_$w.done ] || { /usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal \
      --episodes $e --seeds 1 --first-seed 100 --weights $w --videos 1 --no-progress \
      --out $O/eval_$w > $O/eval_$w.log 2>&1 && touch $O/eval_$w.done; }
done
