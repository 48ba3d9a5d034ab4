#!/usr/bin/env bash
# Diagnostic (not a leaderboard cell): does the multi-toy CleanTable fail because the demos choose the next toy by
# distance (the nearest to the gripper: a different first toy from episode to episode)? The same 200 three-toy
# demos (seeds 0 on) with the expert storing the toys in one order of kinds (toy_order=listed: pineapple, apple,
# banana), then the quick oracle_state recipe at the 8000 steps of the leaderboard's three-toy cell (0 % of 50).
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/CleanTable_toy_order
R=runs/diag/CT3_listed
sg-bench collect --env sg_bench/CleanTable-v0 --kwarg num_toys=3 --episodes 200 --out $R/store --obs-mode state --workers 1 \
  --expert-option toy_order=listed --quiet
sg-bench train --method oracle_state --tier quick --data $R/store --out $R/oracle_state --steps 8000 --threads 1 --quiet
cp $R/oracle_state/evals.csv $D/oracle_state_evals.csv
sg-bench evaluate --checkpoint $R/oracle_state/snapshots/step_0008000.pt --episodes 50 \
  --results $D/oracle_state.jsonl --quiet
echo DONE
