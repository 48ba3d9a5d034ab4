# Diagnostic (not a leaderboard cell): FeedAnimals with the animal fixed to the giraffe, the quick scene_graph recipe.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=runs/diag/FA_giraffe
sg-bench collect --env sg_bench/FeedAnimals-v0 --episodes 200 --out $D/store --size 64 --kwarg animal=giraffe --workers 1 --quiet
sg-bench train --method scene_graph --tier quick --data $D/store --out $D/train --threads 1 --set train.eval_every=0 --quiet
sg-bench evaluate --checkpoint $D/train/snapshots/step_0012000.pt --kwarg animal=giraffe --episodes 50 --results $D/results.jsonl --quiet
echo DONE
