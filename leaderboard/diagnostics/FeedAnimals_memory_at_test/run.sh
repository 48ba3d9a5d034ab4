# Diagnostic (not a leaderboard cell): does the FeedAnimals scene_graph checkpoint of training seed 1 use its
# memory? The same weights evaluated with the graph's memory switched off at test time, on the leaderboard's 50
# evaluation seeds; the memory-on rows are the leaderboard's own (same checkpoint, same seeds, same commit).
set -e
. /work/venv/bin/activate; export MUJOCO_GL=egl OMP_NUM_THREADS=1; cd /work/main
D=leaderboard/diagnostics/FeedAnimals_memory_at_test
python $D/memory_off.py runs/sweep/quick/FeedAnimals/default/scene_graph/seed1/train-976ac991be/snapshots/step_0012000.pt \
  $D/memory_off.jsonl 50
python leaderboard/diagnostics/FeedAnimals_which_fruit/which_fruit.py $D/memory_off.jsonl > $D/which_fruit_memory_off.txt
python $D/paired.py leaderboard/results.jsonl $D/memory_off.jsonl > $D/paired.txt
