# Diagnostic (not a leaderboard cell): which fruit do the failing FeedAnimals graph policies go for? Evaluates
# the leaderboard's quick scene_graph checkpoint and the 400-demo diagnostic's checkpoint again on the first 20
# evaluation seeds, now that every row records the gripper's closest approach to each object and what it held
# (GraspProbe), then tabulates them with which_fruit.py.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=leaderboard/diagnostics/FeedAnimals_which_fruit
sg-bench evaluate --checkpoint runs/sweep/quick/FeedAnimals/default/scene_graph/seed0/train-032beec1c4/snapshots/step_0012000.pt \
  --episodes 20 --results $D/leaderboard_checkpoint.jsonl --quiet
sg-bench evaluate --checkpoint runs/diag/FA_400/train/snapshots/step_0012000.pt \
  --episodes 20 --results $D/400_demos_checkpoint.jsonl --quiet
python $D/which_fruit.py $D/leaderboard_checkpoint.jsonl $D/400_demos_checkpoint.jsonl | tee $D/which_fruit.txt
echo DONE
# The addenda's per-cell tables, from the leaderboard's own rows (no new evaluation):
# (cells with a second training seed are named METHOD:0 / METHOD:1, their files *_cell.txt / *_seed1_cell.txt)
for c in visible_objects:0 sg_no_3d:0 sg_no_location:0 rgb ptp; do
  python $D/which_fruit.py --cell $c leaderboard/results.jsonl > $D/${c%:0}_cell.txt
done
for c in scene_graph visible_objects sg_no_3d sg_no_location; do
  python $D/which_fruit.py --cell $c:1 leaderboard/results.jsonl > $D/${c}_seed1_cell.txt
done
