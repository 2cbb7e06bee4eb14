#!/usr/bin/env bash
# Session 31, issue 17 req. 5: the 45-minute default as a VM of session 25's pace would train it.
# On session 25's VM `python train.py --scale mini` trained 12,664 steps in its budget (0.176 s a
# step); on this VM it trains 3,493. This run trains the default (DGDP + SFFG on, the stride-2
# `mini`, online weights; the policy EMA 0.999 is kept beside them, it does not change the
# optimizer's trajectory) on ONE 12,664-step cosine schedule, the time budget off, so that the
# new default's execution (re-query every 4 steps) can be scored at the step count a fast VM's
# 45 minutes reach. Resumable: run it again and it continues from the newest checkpoint.
# The machine alone. Usage: docs/s31_runs/fast_pace.sh [ROOT]   (ROOT default /tmp/s31)
set -u
R=${1:-/tmp/s31}; W=$R/wt; run=$R/fast_s0; log=$R/fast_s0.train.log
here=${HERE:-$(cd "$(dirname "$0")/../.." && pwd)}  # the repository to clone (HERE= when the script is copied)
mkdir -p $R
[ -d $W ] || git clone -q "$here" $W
# The default's demos (collection seed 0, the same 500 every default run collects).
[ -d $R/data ] || cp -a "${DATA_FROM:-/tmp/s28/data}" $R/data
cd $W || exit 1
export PYTHONPATH=$W
git log -1 --format='%H %s' > $R/fast_s0.commit.txt
stdbuf -oL vmstat -t 30 >> $R/fast_s0.vmstat.log &
trap "kill $!" EXIT
cat /proc/loadavg >> $R/fast_s0.load.txt
if [ -f $run/config.json ]; then
  /usr/bin/time -v python train.py --resume $run --no-progress >> $log 2>&1
else
  /usr/bin/time -v python train.py --scale mini --data $R/data --out $run --seed 0 \
    --budget-min 0 --steps 12664 --train.policy-ema 0.999 --save-every 1000 \
    --train.keep-checkpoints 20 --eval-episodes 0 --no-progress > $log 2>&1
fi && touch $run.trained
