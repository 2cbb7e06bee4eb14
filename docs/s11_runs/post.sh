#!/usr/bin/env bash
set -u
cd /work/main
R=/tmp/exp/s11
while [ ! -f $R/leevla_s1.trained ]; do sleep 5; done
python -m leevla_jax.evaluation.heldout --checkpoint $R/leevla_s1 --data /tmp/exp/heldout/goal --out $R/leevla_s1.heldout.json > $R/leevla_s1.heldout.log 2>&1
touch $R/s1_eval_start
/usr/bin/time -v python eval.py --checkpoint $R/leevla_s1 --suite goal --episodes 50 --seeds 1 --videos 0 --no-progress --out $R/leevla_s1.eval > $R/leevla_s1.eval.log 2>&1
touch $R/s1_eval_done
# wait for any test run of mine to end (timed part below: the machine alone)
while pgrep -f "pytest" > /dev/null; do sleep 5; done
uptime > $R/timing.load
/usr/bin/time -v python eval.py --checkpoint /tmp/exp/req6/leevla_s0 --suite goal --episodes 50 --seeds 3 --no-progress --out $R/leevla_s0.eval3 > $R/leevla_s0.eval3.log 2>&1
uptime >> $R/timing.load
python -m bench.eval_workers --checkpoint /tmp/exp/req6/leevla_s0 --episodes 5 --seeds 1 --workers 1 2 --repeats 1 --json $R/eval_workers.json > $R/eval_workers.log 2>&1
uptime >> $R/timing.load
touch $R/post_done
