"""Evaluation on worker processes against the same evaluation in one process: wall time and identical rows.

    python benchmarks/eval_workers.py [--checkpoint C.pt | --env PineappleBowl-v0] [--episodes 4] [--workers 2]

With a checkpoint, its agent is evaluated on its training env (one torch thread per process); without one, the
observed expert on `--env`, rendering its cameras and wrapped in the scene graph, so each step costs what a graph
policy's env and perception cost. The same seeds run first in-process (``workers=1``) and then on `--workers`
spawned processes (`sg_bench.bench.evaluate.evaluate(workers=N)`), each into its own temporary results log. It
prints the wall seconds of each, the speed-up, and whether every row is the same but for its timing columns.
The speed-up is bounded by the free cores: run it on an idle machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from sg_bench.bench.evaluate import EvalConfig, evaluate, expert_factory, expert_method, expert_policy
from sg_bench.envs.ids import resolve_env_id


def untimed(row: dict) -> dict:
    return {k: v for k, v in row.items() if not k.endswith(("_ms", "_s"))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--env", default="PineappleBowl-v0")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.checkpoint:
        from sg_bench.bench.learned import CheckpointPolicy, checkpoint_eval

        agent, cfg = checkpoint_eval(args.checkpoint)
        factories = {1: lambda env: agent, args.workers: CheckpointPolicy(args.checkpoint)}
        what = f"{cfg.method} checkpoint {args.checkpoint}"
    else:
        env_id = resolve_env_id(args.env)
        cfg = EvalConfig(env_id, method=expert_method("observed"), obs_mode="rgbd", graph_kwargs={},
                         policy=expert_policy(env_id, "observed"))
        factories = {1: expert_factory("observed"), args.workers: expert_factory("observed")}
        what = f"observed expert on {env_id}, cameras and scene graph"
    print(f"{what}: {args.episodes} episodes")
    rows, wall = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers, factory in factories.items():
            t0 = time.perf_counter()
            rows[workers] = evaluate(factory, cfg.env_id, args.episodes, config=cfg, workers=workers,
                                     log=Path(tmp) / f"workers{workers}.jsonl")
            wall[workers] = time.perf_counter() - t0
            steps = sum(r["steps"] for r in rows[workers])
            print(f"workers={workers}: {wall[workers]:.1f} s wall, {steps} steps, "
                  f"{steps / wall[workers]:.1f} steps/s")
    same = [untimed(a) for a in rows[1]] == [untimed(b) for b in rows[args.workers]]
    print(f"speed-up {wall[1] / wall[args.workers]:.2f}x on {args.workers} processes; rows the same but for "
          f"timings: {same}")


if __name__ == "__main__":
    main()
