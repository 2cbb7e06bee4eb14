#!/usr/bin/env bash
# Session 31, issue 17 req. 5: fast_pace.sh's 12,664-step run scored with eval.py, in the order
# they ran: on the 200 design-search episodes of req. 7's curve (goal, 20 per task, evaluation
# seed 100) online weights re-querying every 4 steps (the new default's execution), online whole
# chunks (the protocol of session 25's 65.9 %), the policy EMA re-querying every 4; then 300 more
# episodes (30 per task, evaluation seed 101) online re-querying every 4; then, on seed 100's 200,
# online re-querying every 2 and every 6. A spec is WEIGHTS:K[:SEED:EPISODES_PER_TASK].
# The machine alone; resumable.
# Usage: [RESULTS=DIR] docs/s31_runs/evals.sh ROOT   (ROOT: fast_pace.sh's, e.g. /tmp/s31)
set -u
R=${1:?ROOT}; W=$R/wt; results=${RESULTS:-$(cd "$(dirname "$0")" && pwd)/results}
run=$R/fast_s0
cd $W || exit 1
export PYTHONPATH=$W
for spec in online:4 online:8 ema:4 online:4:101:30 online:2 online:6; do
  IFS=: read -r weights k seed episodes <<< "$spec"
  seed=${seed:-100}; episodes=${episodes:-20}
  name=fast_s0_${weights}.replan$k; [ "$seed" = 100 ] || name=$name.seed$seed
  [ -f $results/$name.results.json ] && continue
  uptime > $results/$name.load_before.txt
  /usr/bin/time -v python eval.py --checkpoint $run --weights $weights --suite goal \
    --episodes $episodes --seeds 1 --first-seed $seed --videos 0 --no-progress --out $R/$name \
    --replan-every $k > $results/$name.log 2>&1 \
    && cp $R/$name/results.json $results/$name.results.json
done
