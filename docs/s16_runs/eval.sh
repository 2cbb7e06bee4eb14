#!/usr/bin/env bash
# Session 16: evaluate run $1 (under /tmp/exp/s16) as session 12's ema_s0 (online weights) was:
# goal, 20 episodes per task, evaluation seed 100 (not a headline seed), two eval workers; the
# held-out L1 on the 50 held-out demos rendered at the run's resolution ($2: heldout dir).
set -u
cd ${W:-/tmp/exp/wt16}
export PYTHONPATH=${W:-/tmp/exp/wt16}
R=${RUNS:-/tmp/exp/s16}  # RUNS, W: the run folder and worktree (session 17 reuses this script)
n=$1; H=$2; [ -d $H/goal ] && H=$H/goal  # the suite's folder of the held-out demos
[ -f $R/$n.heldout.json ] || python -m leevla_jax.evaluation.heldout --checkpoint $R/$n \
    --data $H --out $R/$n.heldout.json > $R/$n.heldout.log 2>&1
[ -f $R/$n.evaluated ] || { /usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal \
    --episodes 20 --seeds 1 --first-seed 100 --videos 1 --no-progress \
    --out $R/$n.eval > $R/$n.eval.log 2>&1 && touch $R/$n.evaluated; }
