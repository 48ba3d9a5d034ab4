#!/usr/bin/env bash
# The same listed-order store (run.sh), the quick oracle_state recipe at the tier's own budget for it (40 passes
# over its training windows, capped at 30000 steps), as the leaderboard's cells now train.
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/CleanTable_toy_order
R=runs/diag/CT3_listed
sg-bench train --method oracle_state --tier quick --data $R/store --out $R/oracle_state_tier --threads 1 --quiet
cp $R/oracle_state_tier/evals.csv $D/oracle_state_tier_evals.csv
sg-bench evaluate --checkpoint $R/oracle_state_tier/snapshots/step_0030000.pt --episodes 50 \
  --results $D/oracle_state_tier.jsonl --quiet
echo DONE
