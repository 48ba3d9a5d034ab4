#!/usr/bin/env bash
# FeedGiraffe rgb at the quick tier's recipe and budget (the sweep's store and training seed), with the cheaper step:
# bf16 autocast over the training forward and the ResNet in channels-last layout. Its leaderboard cell, the same
# recipe in float32 and the default layout, is the comparison.
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/rgb_fast_step
R=runs/diag/rgb_fast_step
sg-bench train --method rgb --tier quick --data runs/sweep/data/quick/FeedGiraffe/default --out $R/FeedGiraffe \
  --set train.bf16=true --set encoder.channels_last=true --threads 1 --quiet
cp $R/FeedGiraffe/evals.csv $D/FeedGiraffe_evals.csv
sg-bench evaluate --checkpoint $R/FeedGiraffe/last.pt --episodes 50 --results $D/FeedGiraffe.jsonl --quiet
echo DONE
