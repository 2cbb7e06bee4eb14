#!/usr/bin/env bash
# Session 14, issue 17: the default `mini` trained on a DART collection ($1 = dart_noise, $2 =
# training seed): the same command as the default's runs (5,000 steps, batch 16, lr 3e-4), the
# goal demos collected with --dart-noise into /tmp/exp/data/64px-dart<std>/ (train.py collects
# them on the first run, later runs reuse them). Resumable.
set -u
cd /tmp/exp/wt14
export PYTHONPATH=/tmp/exp/wt14
R=/tmp/exp/s14; d=$1; s=$2; n=dart${d}_s$s
if [ -f $R/$n/config.json ]; then
  python train.py --resume $R/$n --no-progress >> $R/$n.train.log 2>&1 && touch $R/$n.trained
else
  /usr/bin/time -v python train.py --scale mini --data /tmp/exp/data --out $R/$n --seed $s \
     --dart-noise $d --eval-episodes 0 --no-progress > $R/$n.train.log 2>&1 && touch $R/$n.trained
fi
