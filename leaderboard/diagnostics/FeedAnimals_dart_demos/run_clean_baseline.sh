# The clean-demo baseline of this diagnostic, retrained because the leaderboard cell's checkpoint is not on this
# machine: the quick oracle_state recipe on the quick sweep's clean FeedAnimals store (in-training evaluations off),
# evaluated on the same 50 seeds, so that its rows carry GraspProbe's which-fruit fields.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=leaderboard/diagnostics/FeedAnimals_dart_demos
R=runs/diag/FA_clean_oracle
sg-bench train --method oracle_state --tier quick --data runs/sweep/data/quick/FeedAnimals/default --out $R --threads 1 --set train.eval_every=0 --quiet
sg-bench evaluate --checkpoint $R/snapshots/step_0008000.pt --episodes 50 --results $D/oracle_state_clean_retrained.jsonl --quiet
echo DONE
