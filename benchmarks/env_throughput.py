"""Env steps per second for every task, with every camera (RGB-D + segmentation) and in obs_mode="state",
against raw ``mj_step`` of the same model in the same run (one process, one core).

    python benchmarks/env_throughput.py [--steps 300] [--size 128] [--env ID ...] [--kwarg KEY=VALUE ...]

``--kwarg`` passes env kwargs to every env (e.g. ``--kwarg base_controller=learned`` for the legged Spot base).

Prints a markdown table: steps/s with cameras, steps/s in state mode, the physics-only rate (mj_step at the
env's 15 Hz control period, i.e. `n_substeps` mj_steps), and the camera mode's cost as a ratio to physics.
Actions are random (seeded), so the arm moves and collides as in a rollout.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402
from sg_bench.argtypes import parse_kwargs, positive_int  # noqa: E402
from sg_bench.envs import ALL_IDS  # noqa: E402


def env_rate(env_id: str, steps: int, **kwargs) -> float:
    env = sg_bench.make(env_id, **kwargs)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(10):  # warm-up (GL context, caches)
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def physics_rate(env_id: str, steps: int, **kwargs) -> tuple[float, float]:
    """Control periods per second of raw mj_step on the env's model, and raw mj_step calls per second."""
    env = sg_bench.make(env_id, obs_mode="state", **kwargs).unwrapped
    env.reset(seed=0)
    model, data, n = env.model, env.data, env.n_substeps
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=n)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt, steps * n / dt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=300)
    parser.add_argument("--size", type=positive_int, default=128)
    parser.add_argument("--env", nargs="*", default=list(ALL_IDS), help="ids (the sg_bench/ prefix may be left out)")
    parser.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    kwargs = parse_kwargs(args.kwarg)
    print(f"machine: {platform.node()} ({platform.processor() or platform.machine()}), mujoco {mujoco.__version__}, "
          f"MUJOCO_GL={os.environ['MUJOCO_GL']}, image {args.size}x{args.size}, {args.steps} steps each"
          f"{', env kwargs ' + str(kwargs) if kwargs else ''}\n")
    print("| task | steps/s, all cameras RGB-D + seg | steps/s, state | raw mj_step, control periods/s | mj_step/s "
          "| camera step / physics |")
    print("|---|---:|---:|---:|---:|---:|")
    for env_id in args.env:
        cam = env_rate(env_id, args.steps, image_size=args.size, **kwargs)
        state = env_rate(env_id, args.steps, obs_mode="state", **kwargs)
        phys, raw = physics_rate(env_id, args.steps, **kwargs)
        print(f"| {env_id} | {cam:.0f} | {state:.0f} | {phys:.0f} | {raw:.0f} | {phys / cam:.1f}x |")


if __name__ == "__main__":
    main()
