#!/usr/bin/env bash
# ThrowTrash's state policy with ACT's deterministic chunk head (L1 regression of the action window, no sampling)
# beside the diffusion head: the learnability run's store, seed, steps and evaluation schedule, the head the only
# change. Its comparison: ../learnability/runs/ThrowTrash/oracle_state_steps30000_seed0 (64 % [50, 76] of 50).
set -e
export MUJOCO_GL=egl OMP_NUM_THREADS=1
cd "$(dirname "$0")/../../.."
D=leaderboard/diagnostics/chunk_head
R=runs/diag/chunk_head/ThrowTrash
# the learnability runs' ThrowTrash store (200 demos from seed 0, no rendering); a no-op where it is collected
sg-bench collect --env sg_bench/ThrowTrash-v0 --episodes 200 --seed 0 --size 128 --obs-mode state --workers 1 \
  --out runs/learnability/ThrowTrash/data --quiet
sg-bench train --method oracle_state --tier quick --data runs/learnability/ThrowTrash/data --out $R --steps 30000 \
  --set train.eval_every=3000 --set train.checkpoint_every=3000 --set diffusion.head=chunk --threads 1 --quiet
cp $R/evals.csv $D/ThrowTrash_evals.csv
cp $R/config.json $D/ThrowTrash_config.json
sg-bench evaluate --checkpoint $R/snapshots/step_0030000.pt --episodes 50 --results $D/ThrowTrash.jsonl --quiet
# the same head against the diffusion head on FeedGiraffe's state policy, 3000 steps each (does the head learn at all?)
sg-bench collect --env sg_bench/FeedGiraffe-v0 --episodes 200 --seed 0 --size 128 --obs-mode state --workers 1 \
  --out runs/learnability/FeedGiraffe/data --quiet
for head in chunk diffusion; do
  sg-bench train --method oracle_state --tier quick --data runs/learnability/FeedGiraffe/data \
    --out runs/diag/chunk_head/FeedGiraffe_$head --steps 3000 --set train.eval_every=1500 \
    --set train.checkpoint_every=1500 --set diffusion.head=$head --threads 1 --quiet
  cp runs/diag/chunk_head/FeedGiraffe_$head/evals.csv $D/FeedGiraffe_${head}_evals.csv
done
echo DONE
