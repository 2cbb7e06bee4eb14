#!/usr/bin/env bash
# Session 28, issue 17 req. 7: the stride-2 default (the `mini` command as it is, DGDP + SFFG on)
# trained to 24,000 steps on one cosine schedule with the policy EMA 0.999 (so that its
# intermediate checkpoints are usable, as session 18's curve did), the time budget off,
# a checkpoint every 1,000 steps, all kept. Resumable across sessions on the same VM: run it
# again and it continues from the newest checkpoint (`train.py --resume`); the schedule stays
# the 24,000-step one. The machine alone. Evaluations: docs/s28_runs/evals.sh.
# Usage: docs/s28_runs/curve.sh [ROOT]   (ROOT default /tmp/s28; the clone is ROOT/wt)
set -u
R=${1:-/tmp/s28}; W=$R/wt; run=$R/curve_s0; log=$R/curve_s0.train.log
here=$(cd "$(dirname "$0")/../.." && pwd)
mkdir -p $R
[ -d $W ] || git clone -q "$here" $W
# The default's demos (collection seed 0, the same 500 every default run collects).
[ -d $R/data ] || cp -a "${DATA_FROM:-/tmp/s26/leevla_s1/data}" $R/data
cd $W && export PYTHONPATH=$W
git log -1 --format='%H %s' > $R/curve_s0.commit.txt
stdbuf -oL vmstat -t 30 >> $R/curve_s0.vmstat.log &
trap "kill $!" EXIT
cat /proc/loadavg >> $R/curve_s0.load.txt
if [ -f $run/config.json ]; then
  /usr/bin/time -v python train.py --resume $run --no-progress >> $log 2>&1
else
  /usr/bin/time -v python train.py --scale mini --data $R/data --out $run --seed 0 \
    --budget-min 0 --steps 24000 --train.policy-ema 0.999 --save-every 1000 \
    --train.keep-checkpoints 30 --eval-episodes 0 --no-progress > $log 2>&1
fi && touch $run.trained
