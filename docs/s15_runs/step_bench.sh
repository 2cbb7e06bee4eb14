#!/usr/bin/env bash
# Session 15: the train step of the default `mini` and of its keypoint variant, alternated twice in
# one run (python -m bench.bench_train_step, batch 16, 7 repeats each), the trainings paused.
set -u
cd /work/main
for i in 1 2; do
  python -m bench.bench_train_step --scale mini --batch-size 16 --repeats 7 --json /tmp/exp/s15/step_default_$i.json
  python -m bench.bench_train_step --scale mini --model-config /tmp/exp/s15/keypoints.model.json --batch-size 16 --repeats 7 --json /tmp/exp/s15/step_kp_$i.json
done
