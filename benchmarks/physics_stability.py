"""Does any in-range action keep the physics stable? Uniform random actions per env, counting the episodes the env
truncated because MuJoCo found a diverging simulation and reset it (``info["sim_unstable"]``).

    python benchmarks/physics_stability.py [--envs sg_bench/ThrowTrash-v0 ...] [--episodes 5] [--steps 200]

Two action schedules: a new uniform random action every step, and one held for 25 steps (the arm gets to each
random pose and presses there). For the Spot envs the same episodes run again with the arm's speed limit lifted
(`ARM_MAX_SPEED`), the baseline measured in the same run: the limit is what keeps the wrist from being slammed
into the body.
"""

from __future__ import annotations

import argparse
import os
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402, F401
from sg_bench.envs.spot import base as spot_base  # noqa: E402

DEFAULT_ENVS = ("sg_bench/ThrowTrash-v0", "sg_bench/HeatUpTea-v0", "sg_bench/PineappleBowl-v0",
                "sg_bench/CleanTable-v0")


def unstable_episodes(env: gym.Env, episodes: int, steps: int, hold: int) -> int:
    """Episodes of uniform random actions (a new one every `hold` steps) that ended with ``sim_unstable``."""
    n = 0
    for seed in range(episodes):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for t in range(steps):
            if t % hold == 0:
                action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            if info.get("sim_unstable"):
                n += 1
            if terminated or truncated:
                break
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # the env's own warning per unstable episode
    print(f"uniform random actions, {args.episodes} episodes of up to {args.steps} steps: unstable episodes")
    print(f"{'env':28s} {'setting':22s} {'new every step':>15s} {'held 25 steps':>14s}")
    limit = spot_base.ARM_MAX_SPEED
    for env_id in args.envs:
        env = gym.make(env_id, obs_mode="state", max_episode_steps=args.steps)
        spot = isinstance(env.unwrapped, spot_base.SpotEnv)
        settings = [("arm limit lifted", 1e9), (f"arm limit {limit:g} rad/s", limit)] if spot else [("default", None)]
        for name, value in settings:
            if value is not None:
                spot_base.ARM_MAX_SPEED = value
            counts = [unstable_episodes(env, args.episodes, args.steps, hold) for hold in (1, 25)]
            print(f"{env_id.split('/')[-1]:28s} {name:22s} {counts[0]:>10d} / {args.episodes} "
                  f"{counts[1]:>9d} / {args.episodes}")
        spot_base.ARM_MAX_SPEED = limit
        env.close()


if __name__ == "__main__":
    main()
