#!/usr/bin/env bash
# The leaderboard cells' checkpoints of quick FeedAnimals sg_no_3d and visible_objects, replanning every 4 steps
# instead of the trained 8 (same weights), on the first 20 evaluation seeds; which_fruit.py tabulates the rows.
set -euo pipefail
D=leaderboard/diagnostics/FeedAnimals_memory_hover
R=runs/sweep/quick/FeedAnimals/default
export MUJOCO_GL=egl OMP_NUM_THREADS=1
sg-bench evaluate --checkpoint $R/sg_no_3d/seed0/train-*/snapshots/step_0012000.pt --episodes 20 \
  --set diffusion.n_action_steps=4 --results $D/sg_no_3d_n4.jsonl --quiet &
sg-bench evaluate --checkpoint $R/visible_objects/seed0/train-*/snapshots/step_0012000.pt --episodes 20 \
  --set diffusion.n_action_steps=4 --results $D/visible_objects_n4.jsonl --quiet &
wait
python leaderboard/diagnostics/FeedAnimals_which_fruit/which_fruit.py $D/sg_no_3d_n4.jsonl $D/visible_objects_n4.jsonl \
  | tee $D/which_fruit.txt
