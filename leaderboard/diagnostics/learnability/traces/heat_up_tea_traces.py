"""Trace a HeatUpTea state policy against the scripted expert on the same seeds: where the base stops for the
door, how far the grip is from the handle when the gripper closes, and whether the cup is still held at the end.

    python leaderboard/diagnostics/learnability/traces/heat_up_tea_traces.py CHECKPOINT SEED[,SEED...]

Printed per seed and actor (``expert`` = the privileged expert, ``policy`` = the checkpoint): the base pose at its
first arm move, the grip-to-handle distance when the gripper first closes after it, whether the door was held, the
door's largest angle, and at the episode's end whether the cup is in the gripper and inside the oven.
"""

import sys

import numpy as np

from sg_bench.bench.learned import checkpoint_eval
from sg_bench.envs.experts import make_expert
from sg_bench.envs.rollout import run_episode


def trace(env, policy, seed: int) -> dict:
    u, log = env.unwrapped, []

    def on_step(*_):
        log.append({"manip": u.manipulating, "grip": float(u.data.ctrl[u.gripper_act]), "base": u.base.pose(u.data),
                    "to_handle": float(np.linalg.norm(u.grip_position() - u.from_microwave(u.handle()))),
                    "door": u.door_angle(), "door_held": u.holding("microwave_door"), "cup_held": u.holding("cup"),
                    "inside": u.cup_inside()})

    run_episode(env, policy, seed, on_step=on_step)
    first = next((i for i, r in enumerate(log) if r["manip"]), None)
    close = None if first is None else next(
        (r for r in log[first:] if r["grip"] > log[first]["grip"] + 0.3), None)  # the gripper's first closing move
    return {"stop": None if first is None else np.round(log[first]["base"], 3).tolist(),
            "to_handle_at_close": None if close is None else round(close["to_handle"], 3),
            "door_held": any(r["door_held"] for r in log), "door_max": round(max(r["door"] for r in log), 2),
            "cup_held_at_end": log[-1]["cup_held"], "cup_inside_at_end": log[-1]["inside"]}


def main() -> int:
    path, seeds = sys.argv[1], [int(s) for s in sys.argv[2].split(",")]
    agent, cfg = checkpoint_eval(path)
    env = cfg.make_env()
    print(f"checkpoint {path}")
    for seed in seeds:
        for name, policy in (("expert", make_expert(env, knowledge="privileged")), ("policy", agent)):
            print(seed, name, trace(env, policy, seed), flush=True)
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
