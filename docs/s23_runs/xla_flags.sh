#!/bin/bash
# Session 23: XLA:CPU options for the training process (issue 17, req. 2). Times the `mini`
# train step (B = 16, 48 language tokens, median of 7 steps; bench/bench_train_step.py) in one
# process per option, the options alternating over ROUNDS rounds so that the VM's drift falls
# on all of them alike. Writes OUT/NAME_rR.json (an option XLA rejects leaves NAME_rR.err).
# Usage: docs/s23_runs/xla_flags.sh OUT [ROUNDS] [bench flags, e.g. --ablate p2p mc dpp sdg]
# (the machine alone).
set -uo pipefail
out=${1:?OUT}
rounds=${2:-2}
shift 2 || shift $#
mkdir -p "$out"
variants=(
  "base|"
  "xnn_graph_greedy|--xla_cpu_experimental_xnn_graph_fusion_mode=XNN_GRAPH_FUSION_MODE_GREEDY"
  "xnn_fusions|--xla_cpu_experimental_xnn_fusion_type=dot,eltwise,reduce"
  "no_xnnpack|--xla_cpu_use_xnnpack=false"
  "onednn|--xla_cpu_use_onednn=true"
  "vector_512|--xla_cpu_prefer_vector_width=512"
)
for r in $(seq 1 "$rounds"); do
  for v in "${variants[@]}"; do
    name=${v%%|*}
    flags=${v#*|}
    cat /proc/loadavg > "$out/${name}_r$r.load"
    XLA_FLAGS="$flags" python bench/bench_train_step.py --scale mini --batch-size 16 --repeats 7 \
      "$@" --json "$out/${name}_r$r.json" > "$out/${name}_r$r.out" 2> "$out/${name}_r$r.err" \
      && rm -f "$out/${name}_r$r.err"
    echo "$name r$r: $(tail -1 "$out/${name}_r$r.out" 2>/dev/null)"
  done
done
