#!/usr/bin/env bash
# Session 19: the evaluations of the curve's continuation (docs/RESULTS.md "Session 19"), as its
# checkpoints appear (resumable: a finished evaluation is skipped), with session 18's `ev`: the
# 200 design-search episodes (goal, 20 per task, evaluation seed 100) and held-out L1 on the
# version-4 held-out demos, for one checkpoint step and weight set.
R=/tmp/exp/s19; source "$(dirname "$0")/../s18_runs/evals.sh"
W=/tmp/exp/wt17b
wait_for $R/curve20_s0/checkpoints/16000
ev $W curve20_s0 16000 ema curve_16000_ema
wait_for $R/curve20_s0.trained
ev $W curve20_s0 20000 ema curve_20000_ema
ev $W curve20_s0 20000 online curve_20000_online
