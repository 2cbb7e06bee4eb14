#!/usr/bin/env bash
# Session 14: run $1 (under /tmp/exp/s14) re-queried every $2 steps (issue 17 req. 4), on the
# same 200 episodes as eval.sh (goal, 20 per task, evaluation seed 100, two eval workers).
set -u
cd /tmp/exp/wt14
export PYTHONPATH=/tmp/exp/wt14
R=/tmp/exp/s14
n=$1; k=$2
[ -f $R/$n.replan$k.evaluated ] || { /usr/bin/time -v python eval.py --checkpoint $R/$n \
    --suite goal --episodes 20 --seeds 1 --first-seed 100 --videos 0 --no-progress \
    --replan-every $k --out $R/$n.replan$k.eval > $R/$n.replan$k.eval.log 2>&1 \
    && touch $R/$n.replan$k.evaluated; }
