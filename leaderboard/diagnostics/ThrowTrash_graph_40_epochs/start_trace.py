"""The first steps of ThrowTrash's graph policy beside the observed expert, on the leaderboard's first seeds.

The demos turn left on the spot until the trash can is in view, then back to the box. This prints, per seed, the
robot's heading (degrees, every 10 steps) and the step at which the can's node is first seen, for the expert and
for the checkpoint at each executed-chunk length given (an inference-time field: the same weights). With
``--hide-can`` the policy also runs with the can's node taken out of the graph it reads (the counterfactual: how
much of what it does depends on having seen the can).

    python leaderboard/diagnostics/ThrowTrash_graph_40_epochs/start_trace.py CHECKPOINT [--seeds 8] [--steps 80]
        [--n-action-steps 8 4 2] [--hide-can] > start_trace.txt
"""

from __future__ import annotations

import argparse

import numpy as np

from sg_bench.agents.dataset import make_eval_env
from sg_bench.bench.evaluate import expert_factory
from sg_bench.bench.learned import checkpoint_eval
from sg_bench.envs.rollout import run_episode
from sg_bench.provenance import provenance

ENV = "sg_bench/ThrowTrash-v0"
CAN = "trash_can"


def trace(env, policy, seed: int, steps: int) -> str:
    u, can = env.unwrapped, env.entities.index(CAN)
    yaws, seen = [], []

    def hook(step):
        o = step.next_obs
        yaws.append(float(np.degrees(u.base.pose(u.data)[2])))
        seen.append(bool(((o["sg_node_entity"] == can) & (o["sg_node_visible"] == 1)).any()))

    run_episode(env, policy, seed, on_step=hook, max_steps=steps)
    first = next((t for t, v in enumerate(seen) if v), None)
    return " ".join(f"{y:5.0f}" for y in yaws[::10]) + f" | can first seen at step {first}"


class HideNode:
    """`policy` reading a graph without the nodes of entity index `entity` (their slots emptied)."""

    def __init__(self, policy, entity: int):
        self.policy, self.entity = policy, entity

    def reset(self, seed=None):
        self.policy.reset(seed=seed)

    def act(self, obs, info):
        hide = obs["sg_node_entity"] == self.entity
        obs = dict(obs)
        for key in ("sg_node_mask", "sg_node_visible"):
            obs[key] = np.where(hide, 0, obs[key]).astype(obs[key].dtype)
        return self.policy.act(obs, info)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--steps", type=int, default=80)
    p.add_argument("--n-action-steps", type=int, nargs="+", default=[8, 4, 2])
    p.add_argument("--hide-can", action="store_true")
    args = p.parse_args()
    prov = provenance()
    print(f"# {args.checkpoint}; commit {prov['git_commit']}, machine {prov['machine']}; heading every 10 steps")
    for n in args.n_action_steps:
        agent, _ = checkpoint_eval(args.checkpoint, inference=[f"diffusion.n_action_steps={n}"])
        env = make_eval_env(agent.cfg, ENV, {}, image_size=64)
        print(f"\n## policy, n_action_steps={n}")
        for seed in range(100_000, 100_000 + args.seeds):
            print(f"seed {seed}: {trace(env, agent, seed, args.steps)}", flush=True)
        if args.hide_can:
            print(f"\n## policy, n_action_steps={n}, the can's node hidden from it")
            for seed in range(100_000, 100_000 + args.seeds):
                hidden = HideNode(agent, env.entities.index(CAN))
                print(f"seed {seed}: {trace(env, hidden, seed, args.steps)}", flush=True)
    print("\n## expert_observed")
    for seed in range(100_000, 100_000 + args.seeds):
        print(f"seed {seed}: {trace(env, expert_factory('observed')(env), seed, args.steps)}", flush=True)


if __name__ == "__main__":
    main()
