#!/usr/bin/env bash
# One cell of the quick tier's recipe and budget, on the sweep's store with one of the sweep's training seeds,
# changed only by the --set overrides given after the seed; 50 evaluation episodes on the leaderboard's seeds.
#   run.sh LABEL TASK METHOD SEED --set diffusion.down_dims=[32,64] [--set ...]
# LABEL names the change in the run's folder and evals file (the first run, the U-Net at widths 16/32/64, was
# written before labels, as runs/diag/small_head/PineappleBowl_scene_graph_seed0 and its evals file without one).
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/small_head
label=$1 task=$2 method=$3 seed=$4
shift 4
R=runs/diag/small_head/${label}_${task}_${method}_seed${seed}
sg-bench train --method "$method" --tier quick --data "runs/sweep/data/quick/$task/default" --out "$R" \
  --train-seed "$seed" "$@" --threads 1 --quiet
cp "$R/evals.csv" "$D/${label}_${task}_${method}_seed${seed}_evals.csv"
sg-bench evaluate --checkpoint "$R/last.pt" --episodes 50 --results "$D/$task.jsonl" --quiet
echo DONE
