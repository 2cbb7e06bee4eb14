#!/usr/bin/env bash
# Session 12: held-out L1 of the curve run's checkpoints as they appear (EMA and online); at the
# end of the run, the final checkpoint's closed-loop success on evaluation seed 100 (online
# weights, 10 episodes per task: the session's time) beside its held-out L1.
set -u
cd /tmp/exp/wt
export PYTHONPATH=/tmp/exp/wt
R=/work/runs; n=curve_s0; O=/tmp/exp/s12/curve
mkdir -p $O
heldout() {  # step weights
  [ -f $O/heldout_$1_$2.json ] || nice python -m leevla_jax.evaluation.heldout --checkpoint $R/$n \
      --step $1 --data /tmp/exp/heldout/goal --weights $2 --out $O/heldout_$1_$2.json > $O/heldout_$1_$2.log 2>&1
}
for s in 3000 6000 9000; do
  while [ ! -d $R/$n/checkpoints/$s ]; do sleep 30; done
  sleep 10; heldout $s ema; heldout $s online
done
while [ ! -f $R/$n.trained ]; do sleep 10; done
[ -f $O/eval_online.done ] || { /usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal \
    --episodes 10 --seeds 1 --first-seed 100 --weights online --videos 1 --no-progress \
    --out $O/eval_online > $O/eval_online.log 2>&1 && touch $O/eval_online.done; } &
heldout 12000 online; heldout 12000 ema
wait
