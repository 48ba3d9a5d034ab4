# Diagnostic (not a leaderboard cell): does executing more (or less) of each predicted window let the FeedAnimals graph
# policy commit to one fruit? The leaderboard cell's quick scene_graph checkpoint (trained with 8 of each 16-step
# window executed) evaluated with 15 and with 4 executed, on the first 20 evaluation seeds; no retraining.
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=leaderboard/diagnostics/FeedAnimals_longer_chunks
C=runs/sweep/quick/FeedAnimals/default/scene_graph/seed0/train-032beec1c4/snapshots/step_0012000.pt
for n in 15 4; do
  sg-bench evaluate --checkpoint $C --episodes 20 --set diffusion.n_action_steps=$n --results $D/n_action_steps_$n.jsonl --quiet
done
python leaderboard/diagnostics/FeedAnimals_which_fruit/which_fruit.py \
  leaderboard/diagnostics/FeedAnimals_which_fruit/leaderboard_checkpoint.jsonl $D/n_action_steps_15.jsonl $D/n_action_steps_4.jsonl | tee $D/which_fruit.txt
echo DONE
