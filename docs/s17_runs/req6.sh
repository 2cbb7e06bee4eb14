#!/usr/bin/env bash
# Session 17, issue 17 req. 6 on the version-4 demos: the OFT baseline (--no-p2p --no-mc --no-dpp
# --no-sdg, 6,500 steps = the default's 5,000 at equal wall-clock, session 10) against the
# default, every run scored on the 500 episodes of evaluation seed 0 (50 per task). LEEVLA seed 0
# is the seed-0 part of the headline (section 3); seed 1 is session 16's hold3_s1. Resumable:
# each step is skipped when its output exists. $1 = worktree.
set -u
W=$1; R=/tmp/exp/s17; export PYTHONPATH=$W; cd $W
ev() {  # run dir, name
  [ -f $R/$2.eval50/results.json ] || /usr/bin/time -v python eval.py --checkpoint $1 --suite goal \
      --episodes 50 --seeds 1 --videos 0 --no-progress --out $R/$2.eval50 > $R/$2.eval50.log 2>&1
  [ -f $R/$2.heldout_v4.json ] || python -m leevla_jax.evaluation.heldout --checkpoint $1 \
      --data /tmp/exp/heldout_h3/goal --out $R/$2.heldout_v4.json > $R/$2.heldout_v4.log 2>&1
}
OFT="--steps 6500 --no-p2p --no-mc --no-dpp --no-sdg"
for s in 0 1; do
  [ -f $R/oft_s$s.trained ] || RUNS=$R DATA=/tmp/exp/data_h3 $W/docs/s16_runs/train.sh oft_s$s $s $W $OFT
  ev $R/oft_s$s oft_s$s
  [ $s = 0 ] && ev /tmp/exp/s16/hold3_s1 leevla_s1
done
