# Diagnostic (not a leaderboard cell): do DART-style demos (the expert's actions executed with correlated noise,
# its own corrections recorded) make the quick FeedAnimals recipe recover from its drift? First the privileged
# state recipe (oracle_state: 44 % [31, 58] on the leaderboard with clean demos), the same 200 demos, 64 px,
# seeds 0-199 except where the noisy expert failed.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=leaderboard/diagnostics/FeedAnimals_dart_demos
R=runs/diag/FA_dart
sg-bench collect --env sg_bench/FeedAnimals-v0 --episodes 200 --out $R/store --size 64 --workers 1 --action-noise 0.1 --quiet
sg-bench train --method oracle_state --tier quick --data $R/store --out $R/oracle_state --threads 1 --quiet
cp $R/oracle_state/evals.csv $D/oracle_state_evals.csv
sg-bench evaluate --checkpoint $R/oracle_state/snapshots/step_0008000.pt --episodes 50 --results $D/oracle_state.jsonl --quiet
echo DONE
