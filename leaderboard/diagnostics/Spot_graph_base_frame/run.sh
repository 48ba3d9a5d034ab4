# Diagnostic (not a leaderboard cell): ThrowTrash's scene_graph reading its node centroids in the robot base's frame
# (`obs.centroid_frame=body`: each world centroid seen from the odometry pose in the proprio) through a symlog of
# scale 0.5 m (`obs.centroid_symlog=0.5`), on the quick recipe otherwise (its budget resolved for this store, the
# tier's hidden proprio parts). The store is the quick tier's: 200 successful demos from seed 0 at 64 px.
set -e
. .venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1
D=runs/diag/ThrowTrash
sg-bench collect --env sg_bench/ThrowTrash-v0 --episodes 200 --out $D/data --size 64 --workers 1 --quiet
sg-bench train --method scene_graph --data $D/data --tier quick --out $D/scene_graph_base_frame --threads 1 \
    --set obs.centroid_frame=body --set obs.centroid_symlog=0.5 --quiet
S=$(ls $D/scene_graph_base_frame/snapshots/step_*.pt | tail -1)
sg-bench evaluate --checkpoint $S --episodes 50 \
    --results leaderboard/diagnostics/Spot_graph_base_frame/results.jsonl --quiet
echo DONE
