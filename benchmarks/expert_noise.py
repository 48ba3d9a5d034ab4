"""How much execution noise an expert tolerates (`sg-bench collect --action-noise`): its success rate and how far
the noise pushes the tabletop tcp, or the Spot base, off the path of the same seed's clean episode.

    python benchmarks/expert_noise.py [--env sg_bench/FeedAnimals-v0] [--seeds 10] [--sigmas 0 0.05 0.1 0.2 0.3]

Per sigma: successes, the largest tcp (Spot: base) distance (state observations' proprio) from the nearest point of
the clean path, averaged over the episodes and its maximum, and the mean episode length (the clean episodes are the
baseline, measured in the same run).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402, F401
from sg_bench.data.collect import record_episode  # noqa: E402
from sg_bench.envs.experts import make_expert  # noqa: E402


def position_slice(env) -> tuple[str, slice]:
    """Which proprio values are the position the noise pushes, named by the env's `proprio_parts`: the tabletop
    tcp (x, y, z), or the Spot base's odometry x, y."""
    start, parts = 0, {}
    for name, size in env.unwrapped.proprio_parts():
        parts[name] = slice(start, start + size)
        start += size
    if "tcp_pos" in parts:
        return "tcp", parts["tcp_pos"]
    return "base", slice(parts["base_pose"].start, parts["base_pose"].start + 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="sg_bench/FeedAnimals-v0")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    args = ap.parse_args()
    env = gym.make(args.env, obs_mode="state")
    expert = make_expert(env)
    what, where = position_slice(env)
    clean = {s: record_episode(env, expert, s)[0]["proprio"][:, where] for s in range(args.seeds)}
    print(f"{args.env}, {args.seeds} seeds: sigma | successes | {what} off the clean path, mean of episode maxima "
          "(max) | mean steps")
    for sigma in args.sigmas:
        ok, off, steps = 0, [], []
        for s in range(args.seeds):
            arrays, attrs, success = record_episode(env, expert, s, sigma)
            path = arrays["proprio"][:, where]
            off.append(np.linalg.norm(path[:, None] - clean[s][None], axis=-1).min(axis=1).max())
            ok += success
            steps.append(attrs["steps"])
        print(f"{sigma:5.2f} | {ok:2d}/{args.seeds} | {100 * np.mean(off):4.1f} cm ({100 * np.max(off):4.1f}) | "
              f"{np.mean(steps):.0f}")
    env.close()


if __name__ == "__main__":
    main()
