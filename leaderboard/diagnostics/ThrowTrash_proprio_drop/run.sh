# Diagnostic (not a leaderboard cell): ThrowTrash's graph policy and Visible-Objects with the base velocity and the
# leg joints hidden from their proprioception (obs.proprio_drop), on the quick tier's ThrowTrash store (200
# successful demos from seed 0 at 64 px, the store of ../ThrowTrash_graph_40_epochs), 12000 steps, frozen appearance.
set -e
. .venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1
D=runs/grid2/ThrowTrash/data R=runs/proprio OUT=leaderboard/diagnostics/ThrowTrash_proprio_drop
sg-bench train --method scene_graph --data $D --tier quick --out $R/ThrowTrash_sg_no_vel_legs --steps 12000 \
    --threads 1 --set 'obs.proprio_drop=["base_velocity", "legs"]' --quiet
sg-bench evaluate --checkpoint $R/ThrowTrash_sg_no_vel_legs/snapshots/step_0012000.pt --episodes 50 \
    --results $OUT/results.jsonl --quiet
python leaderboard/diagnostics/ThrowTrash_graph_40_epochs/start_trace.py \
    $R/ThrowTrash_sg_no_vel_legs/snapshots/step_0012000.pt --n-action-steps 8 > $OUT/start_trace.txt
sg-bench train --method visible_objects --data $D --tier quick --out $R/ThrowTrash_vo_no_vel_legs --steps 12000 \
    --threads 1 --no-evaluations --set 'obs.proprio_drop=["base_velocity", "legs"]' --quiet
sg-bench evaluate --checkpoint $R/ThrowTrash_vo_no_vel_legs/snapshots/step_0012000.pt --episodes 50 \
    --results $OUT/results.jsonl --quiet
echo DONE
