#!/bin/bash
# Session 26: issue 17 req. 6's second training seed per arm on the stride-2 default, run one
# after the other with the machine alone: LEEVLA (the default) with --seed 1, then the OFT
# baseline (all of P2P, MC, DPP, SDG off) with --seed 1. Each arm is docs/s22_runs/arm.sh on a
# fresh clone of main; the protocol evaluates evaluation seed 0 (500 episodes), the same initial
# states as session 25's seed-0 arms (default_s0, oft_s0).
# Usage: docs/s26_runs/seeds.sh   (from the repository root)
set -euo pipefail
repo=$(pwd)
results=$repo/docs/s26_runs/results
export EVAL_SEEDS=1 FIRST_SEED=0
rm -rf /tmp/s26
docs/s22_runs/arm.sh "$repo" /tmp/s26/leevla_s1 "$results" default_s1 --seed 1
docs/s22_runs/arm.sh "$repo" /tmp/s26/oft_s1 "$results" oft_s1 --no-p2p --no-mc --no-dpp --no-sdg --seed 1
