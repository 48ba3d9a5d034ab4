"""Demo collection and reading speed: demos per minute and bytes per step per task (one worker process,
128x128 wrist RGB-D + segmentation + sim state), and reader throughput in windows/s.

    python benchmarks/collect.py [--episodes 3] [--size 128]

The reader figures are for the Diffusion Policy image setting (2 observation steps of every camera's RGB +
proprio, 16 action steps), read in random order from the store written here, without and with the decoded-episode
cache (the first read of each episode, which fills the cache, is included).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sg_bench.data.collect import collect  # noqa: E402
from sg_bench.data.dataset import EpisodeWindows  # noqa: E402
from sg_bench.data.store import EpisodeStore  # noqa: E402
from sg_bench.envs import ALL_IDS  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--windows", type=int, default=500)
    parser.add_argument("--env", nargs="*", default=list(ALL_IDS))
    args = parser.parse_args()
    print("| task | demos/min (1 worker) | steps/demo | KiB/step on disk | windows/s, no cache | windows/s, cached |")
    print("|---|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.env:
            out = Path(tmp) / env_id.split("/")[1]
            t0 = time.perf_counter()
            s = collect(env_id, args.episodes, out, image_size=args.size, progress=False)
            minutes = (time.perf_counter() - t0) / 60
            rates = []
            store = EpisodeStore(out)
            rgb = sorted(k for k in store.open_episode(store.episodes()[0]).array_keys() if k.endswith("_rgb"))
            for cache in (0, 4 << 30):
                ds = EpisodeWindows(out, obs_keys=("proprio", *rgb), horizon=16, n_obs_steps=2, cache_bytes=cache)
                rng = np.random.default_rng(0)
                picks = rng.integers(0, len(ds), args.windows)
                t0 = time.perf_counter()
                for i in picks:
                    ds[int(i)]
                rates.append(args.windows / (time.perf_counter() - t0))
            print(f"| {env_id} | {s['new_episodes'] / minutes:.1f} | {s['steps'] / s['episodes']:.0f} | "
                  f"{s['bytes'] / s['steps'] / 1024:.1f} | {rates[0]:.0f} | {rates[1]:.0f} |")


if __name__ == "__main__":
    main()
