# Diagnostic (not a leaderboard cell): ThrowTrash's scene_graph on the epoch budget the learnability runs call for
# (40 passes over the store's training windows, what Budget(12000, epochs=40, max_steps=30000) resolves to on this
# store: 29637 steps) instead of the quick tier's 12000, with the frozen node appearance to pay for it. The store is
# the quick tier's: 200 successful demos from seed 0 at 64 px, collected by the same command as the sweep's.
set -e
. .venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1
D=runs/grid2/ThrowTrash
sg-bench collect --env sg_bench/ThrowTrash-v0 --episodes 200 --out $D/data --size 64 --workers 1 --quiet
sg-bench train --method scene_graph --data $D/data --tier quick --out $D/scene_graph_frozen_e40 --steps 29637 \
    --threads 1 --set encoder.appearance=frozen --set train.eval_every=10000 --quiet
sg-bench evaluate --checkpoint $D/scene_graph_frozen_e40/snapshots/step_0029637.pt --episodes 50 \
    --results leaderboard/diagnostics/ThrowTrash_graph_40_epochs/results.jsonl --quiet
echo DONE
