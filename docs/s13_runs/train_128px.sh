#!/usr/bin/env bash
# Session 13, issue 17 req. 3 (agentview resolution): the default model behind a stride-2 stem on
# 128 px cameras (design-search variant conv4_compact_128px), trained for the default's training
# wall-clock: 5,000 steps x 317 ms / 363 ms (pooled step medians of both configs, same run) = 4,370.
# Data: python -m leevla_jax.data.collect --suite goal --episodes 50 --out /tmp/exp/data/128px --image-size 128
# Resumable: rerun this script (train.py --resume continues from the newest checkpoint).
set -u
cd /tmp/exp/wt13
export PYTHONPATH=/tmp/exp/wt13
R=/tmp/exp/s13; n=px128_s0
if [ -f $R/$n/config.json ]; then
  python train.py --resume $R/$n --no-progress >> $R/$n.train.log 2>&1 && touch $R/$n.trained
else
  python train.py --scale mini --model-config $R/design/conv4_compact_128px.model.json \
     --data /tmp/exp/data --out $R/$n --seed 0 --steps 4370 --save-every 1000 \
     --eval-episodes 0 --no-progress > $R/$n.train.log 2>&1 && touch $R/$n.trained
fi
