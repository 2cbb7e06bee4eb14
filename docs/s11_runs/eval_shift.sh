#!/usr/bin/env bash
set -u
cd /work/main
R=/tmp/exp/s11
n=shift4_s0
while [ ! -f $R/$n.trained ]; do sleep 5; done
uptime > $R/$n.eval.load
/usr/bin/time -v python eval.py --checkpoint $R/$n --suite goal --episodes 50 --seeds 3 --no-progress --out $R/$n.eval3 > $R/$n.eval3.log 2>&1 && touch $R/$n.evaluated
uptime >> $R/$n.eval.load
