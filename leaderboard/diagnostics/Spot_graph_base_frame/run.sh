# Diagnostic, then a leaderboard cell: ThrowTrash's scene_graph reading its node centroids in the robot base's frame
# (`obs.centroid_frame=body`: each world centroid seen from the odometry pose in the proprio) through a symlog of
# scale 0.5 m (`obs.centroid_symlog=0.5`), on the quick recipe otherwise (its budget resolved for this store, the
# tier's hidden proprio parts). The store is the quick tier's: 200 successful demos from seed 0 at 64 px.
set -e
. .venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1
D=runs/diag/ThrowTrash
sg-bench collect --env sg_bench/ThrowTrash-v0 --episodes 200 --out $D/data --size 64 --workers 1 --quiet
sg-bench train --method scene_graph --data $D/data --tier quick --out $D/scene_graph_base_frame --threads 1 \
    --set obs.centroid_frame=body --set obs.centroid_symlog=0.5 --quiet
# The quick tier now reads the Spot graph centroids so (Tier.mobile_centroid_frame, mobile_centroid_symlog): this
# run's config is the tier's ThrowTrash scene_graph seed-0 cell's, to the hash (train-1a4e56ebc3). Linked into the
# sweep's folders, the sweep finds its store and final snapshot and evaluates it as that cell.
mkdir -p runs/sweep/data/quick/ThrowTrash runs/sweep/quick/ThrowTrash/default/scene_graph/seed0
ln -sfn "$PWD/$D/data" runs/sweep/data/quick/ThrowTrash/default
ln -sfn "$PWD/$D/scene_graph_base_frame" runs/sweep/quick/ThrowTrash/default/scene_graph/seed0/train-1a4e56ebc3
sg-bench sweep --tier quick --tasks ThrowTrash --methods scene_graph --train-seeds 1 --root runs/sweep \
    --results leaderboard/results.jsonl
echo DONE
