"""Success of one checkpoint under other inference settings (executed actions per chunk Ta, DDIM steps), on
validation seeds: what changes at test time without retraining.

    python benchmarks/inference_settings.py CHECKPOINT [--episodes 40] [--settings 8,10 4,10 8,20]

Each setting is ``Ta,DDIM``. Seeds are ``VALIDATION_SEED + k`` (50000 + k: disjoint from the demos' seeds and from
the leaderboard's evaluation seeds), the same for every setting; the agent's sampling noise is reseeded per
episode. Prints one JSON line per setting (success, mean subtasks, CPU minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

from sg_bench.agents.diffusion import DiffusionAgent  # noqa: E402
from sg_bench.agents.evaluate import evaluate  # noqa: E402
from sg_bench.envs.rollout import VALIDATION_SEED  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--settings", nargs="+", default=["8,10", "4,10", "8,20"], help="Ta,DDIM pairs")
    args = parser.parse_args()
    for spec in args.settings:
        ta, steps = (int(x) for x in spec.split(","))
        agent = DiffusionAgent.from_checkpoint(args.checkpoint)
        agent.cfg = replace(agent.cfg, diffusion=replace(agent.cfg.diffusion, n_action_steps=ta,
                                                         num_inference_steps=steps))
        agent.sampler.set_timesteps(steps)
        t0 = time.process_time()
        recs = evaluate(agent, episodes=args.episodes, seed=VALIDATION_SEED, progress=False)
        print(json.dumps({"checkpoint": args.checkpoint, "ta": ta, "ddim_steps": steps, "episodes": args.episodes,
                          "seeds": f"{VALIDATION_SEED}-{VALIDATION_SEED + args.episodes - 1}",
                          "success": sum(r["success"] for r in recs) / args.episodes,
                          "mean_subtasks": sum(r["subtasks_completed"] for r in recs) / args.episodes,
                          "cpu_minutes": round((time.process_time() - t0) / 60, 2)}), flush=True)


if __name__ == "__main__":
    main()
