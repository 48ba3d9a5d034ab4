#!/usr/bin/env bash
# Two toys, demos that store them in one order of kinds (pineapple, then apple), the quick oracle_state recipe at
# the tier's own budget for the store; 50 evaluation episodes on the leaderboard's seeds.
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/CleanTable_toy_order
R=runs/diag/CT2_listed
sg-bench collect --env sg_bench/CleanTable-v0 --kwarg num_toys=2 --episodes 200 --out $R/store --obs-mode state \
  --workers 1 --expert-option toy_order=listed --quiet
sg-bench train --method oracle_state --tier quick --data $R/store --out $R/oracle_state_tier --threads 1 --quiet
cp $R/oracle_state_tier/evals.csv $D/two_toys_oracle_state_tier_evals.csv
sg-bench evaluate --checkpoint $R/oracle_state_tier/last.pt --episodes 50 --results $D/two_toys_oracle_state_tier.jsonl \
  --quiet
echo DONE
