#!/usr/bin/env bash
set -u
cd /work/main
R=/tmp/exp/s11; C=/tmp/exp/req6/leevla_s0
python eval.py --checkpoint $C --suite goal --episodes 10 --seeds 1 --first-seed 100 --videos 0 --no-progress --out $R/infer_whole > $R/infer_whole.log 2>&1
python eval.py --checkpoint $C --suite goal --episodes 10 --seeds 1 --first-seed 100 --videos 0 --no-progress --replan-every 4 --out $R/infer_k4 > $R/infer_k4.log 2>&1
python eval.py --checkpoint $C --suite goal --episodes 10 --seeds 1 --first-seed 100 --videos 0 --no-progress --replan-every 2 --temporal-ensemble 0.1 --out $R/infer_te > $R/infer_te.log 2>&1
touch $R/infer_done
