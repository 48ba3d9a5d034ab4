# Diagnostic (not a leaderboard cell): FeedAnimals (animal drawn per episode) with 400 demos instead of the quick
# tier's 200, the quick scene_graph recipe otherwise. Separates "too few demos per target" (about 100 each at 200)
# from "cannot choose the fruit by the animal". The store is the quick sweep store's 200 demos (seeds 0-199) plus
# seeds 200-399, collected by the same command.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=runs/diag/FA_400
[ -e $D/store ] || cp -r runs/sweep/data/quick/FeedAnimals/default $D/store
sg-bench collect --env sg_bench/FeedAnimals-v0 --episodes 400 --out $D/store --size 64 --workers 1 --quiet
sg-bench train --method scene_graph --tier quick --data $D/store --out $D/train --threads 1 --set train.eval_every=0 --quiet
sg-bench evaluate --checkpoint $D/train/snapshots/step_0012000.pt --episodes 50 --results $D/results.jsonl --quiet
echo DONE
