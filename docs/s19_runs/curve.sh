#!/usr/bin/env bash
# Session 19, issue 17 req. 7: the default configuration trained to 20,000 steps in two pieces,
# resumable. $1 = training seed, $2 = the piece-1 run folder (seed 0: session 18's
# /tmp/exp/s18/curve_s0; seed 1: /tmp/exp/s19/curve_s1, trained here if not yet done).
#   piece 1: the default command with --steps 12000 and the policy EMA 0.999 (session 18's run);
#   piece 2: a copy of it resumed with --steps 20000 (`train.py --resume` may change
#            train.steps: the cosine of the steps still to come is then the 20,000-step
#            schedule's, lr 0.38x peak at step 12,000 down to 0.05x at 20,000, docs/TRAINING.md).
# The copy keeps piece 1's folder (its 12,000-step end point) as it was.
set -u
R=/tmp/exp/s19; W=${W:-/tmp/exp/wt17b}; s=$1; p1=$2; p2=$R/curve20_s$s
here=$(cd "$(dirname "$0")/../.." && pwd)
if [ ! -e $p1.trained ]; then
  RUNS=$(dirname $p1) DATA=/tmp/exp/data_h3 $here/docs/s16_runs/train.sh $(basename $p1) $s $W \
    --steps 12000 --save-every 1500 --train.keep-checkpoints 3 --train.policy-ema 0.999 || exit 1
fi
[ -d $p2 ] || cp -a $p1 $p2
cd $W && export PYTHONPATH=$W
/usr/bin/time -v python train.py --resume $p2 --steps 20000 --save-every 4000 --no-progress \
  >> $p2.train.log 2>&1 && touch $p2.trained
