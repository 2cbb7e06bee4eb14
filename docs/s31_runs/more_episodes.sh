#!/usr/bin/env bash
# Session 31: 300 more design-search episodes (goal, 30 per task, evaluation seed 101) for
# fast_pace.sh's run, online weights re-querying every 4 steps (the default's weights and
# execution), after evals.sh. The machine alone.
# Usage: [RESULTS=DIR] docs/s31_runs/more_episodes.sh ROOT   (ROOT: fast_pace.sh's, e.g. /tmp/s31)
set -u
R=${1:?ROOT}; W=$R/wt; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
name=fast_s0_online.replan4.seed101
cd $W || exit 1
export PYTHONPATH=$W
uptime > $results/$name.load_before.txt
/usr/bin/time -v python eval.py --checkpoint $R/fast_s0 --weights online --suite goal \
  --episodes 30 --seeds 1 --first-seed 101 --videos 0 --no-progress --out $R/$name \
  --replan-every 4 > $results/$name.log 2>&1 \
  && cp $R/$name/results.json $results/$name.results.json
