#!/usr/bin/env bash
# Session 16, issue 17: the default `mini` command (5,000 steps, batch 16, lr 3e-4) on the cached
# plain goal demos, with extra train.py flags. $1 = run name, $2 = training seed, $3 = worktree,
# the rest = train.py flags; DATA = the data root (default /tmp/exp/data: the old expert's demos;
# the shorter-hold runs used DATA=/tmp/exp/data_h3, collected by their first run). Resumable.
set -u
R=${RUNS:-/tmp/exp/s16}; n=$1; s=$2; W=$3; shift 3  # RUNS: the run folder (session 17 reuses this)
mkdir -p $R; cd $W
export PYTHONPATH=$W
if [ -f $R/$n/config.json ]; then
  python train.py --resume $R/$n --no-progress >> $R/$n.train.log 2>&1 && touch $R/$n.trained
else
  /usr/bin/time -v python train.py --scale mini --data ${DATA:-/tmp/exp/data} --out $R/$n --seed $s \
     --eval-episodes 0 --no-progress "$@" > $R/$n.train.log 2>&1 && touch $R/$n.trained
fi
