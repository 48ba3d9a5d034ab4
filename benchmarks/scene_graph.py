"""SceneGraphObservation cost per step, alone and as a fraction of the env step, at 1, 4 and 16 objects;
centroid accuracy of the nodes on expert rollouts of every task; the offline graph cache's cost per stored
step; and third-party scenes (Pusher-v5's object behind the arm, Reacher-v5's fitted free camera).

    python benchmarks/scene_graph.py [--steps 200] [--parts cost,accuracy,offline,third_party]

Cost: a real tabletop scene (Panda, wrist camera, 128x128) with K toys in the start view, all named by the
instruction, the ground-truth detector, crop appearance. The wrapper's own update is timed around each call;
the env step is timed in the same run. Accuracy: distance between each visible node's centroid and the centre
of its object's drawn geometry, over 3 expert episodes per task.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402,F401
from sg_bench.data.collect import collect  # noqa: E402
from sg_bench.data.graph_cache import GraphConfig, build_graph_cache, graph_episode  # noqa: E402
from sg_bench.data.store import EpisodeStore  # noqa: E402
from sg_bench.envs import ALL_IDS  # noqa: E402
from sg_bench.envs.experts import expert_episode, make_expert  # noqa: E402
from sg_bench.envs.tabletop.many_toys import ManyToysEnv  # noqa: E402
from sg_bench.wrappers import SceneGraphObservation  # noqa: E402


def cost(num_toys: int, steps: int) -> tuple[float, float, int]:
    env = ManyToysEnv(num_toys=num_toys)
    wrapped = SceneGraphObservation(env, max_nodes=16)
    times = []
    update = wrapped._update

    def timed(obs):
        t0 = time.perf_counter()
        out = update(obs)
        times.append(time.perf_counter() - t0)
        return out

    wrapped._update = timed
    _, info = wrapped.reset(seed=0)
    nodes = info["sg_num_nodes"]
    action = np.zeros(7, np.float32)
    action[6] = -1.0
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    env_ms = (time.perf_counter() - t0) / steps * 1e3
    times.clear()
    for _ in range(steps):
        wrapped.step(action)
    wrapper_ms = float(np.median(times) * 1e3)
    wrapped.close()
    return wrapper_ms, env_ms, nodes


def accuracy() -> dict[str, list[float]]:
    errors: dict[str, list[float]] = {}
    for env_id in ALL_IDS:
        env = SceneGraphObservation(gym.make(env_id))
        expert, base = make_expert(env), env.unwrapped
        for seed in range(3):
            for obs, *_ in expert_episode(env, expert, seed):
                centers = base.object_centers()
                for i in np.flatnonzero(obs["sg_node_visible"]):
                    node = env.nodes[i]
                    name = f"{env_id.split('/')[1].removesuffix('-v0')}/{base.object_names[node.instance_id]}"
                    err = np.linalg.norm(obs["sg_node_centroid"][i] - centers[node.instance_id - 1])
                    errors.setdefault(name, []).append(float(err))
        env.close()
    return errors


def offline(episodes: int = 3, size: int = 128) -> None:
    """Graph cache: build time per stored step (the offline pass), load time per episode (a cache hit)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "store")
        collect("sg_bench/PineappleBowl-v0", episodes, path, image_size=size, progress=False)
        steps = sum(int(EpisodeStore(path).open_episode(n).attrs["steps"]) for n in EpisodeStore(path).episodes())
        t0 = time.perf_counter()
        summary = build_graph_cache(path, GraphConfig())
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        for name in EpisodeStore(path).episodes():
            graph_episode(path, name, GraphConfig(memory=False))
        load = (time.perf_counter() - t0) / episodes
        size_kib = sum(f.stat().st_size for f in os.scandir(summary["path"])) / episodes / 1024
    print(f"\noffline graph cache (PineappleBowl, {size} px, {episodes} episodes, {steps} steps): build "
          f"{build / steps * 1e3:.2f} ms per step ({build:.1f} s, with the env's construction); load + derive a mode "
          f"{load * 1e3:.0f} ms per episode; {size_kib:.0f} KiB per episode on disk")


def third_party(steps: int = 40) -> None:
    """Pusher-v5: object centroid error with MuJoCo's default free view (the arm in front of the object's mask's
    bottom row); Reacher-v5: pixels of the fingertip and target with the fitted free camera."""
    import mujoco

    base = gym.make("Pusher-v5")
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(base.unwrapped.model, cam)
    env = SceneGraphObservation(base, instruction="push the object to the goal", image_size=96,
                                camera=f"free:{cam.azimuth},{cam.elevation},{cam.distance}")
    obs, _ = env.reset(seed=0)
    errs = []
    for _ in range(steps):
        for i, node in enumerate(env.nodes):
            if obs["sg_node_visible"][i] and env.adapter.instance_names[node.instance_id] == "object":
                errs.append(np.linalg.norm(obs["sg_node_centroid"][i] - env.unwrapped.data.xpos[node.instance_id]))
        obs, *_ = env.step(env.action_space.sample())
    env.close()
    print(f"\nPusher-v5, default free view, 96 px: object centroid error median {100 * np.median(errs):.1f} cm, "
          f"max {100 * np.max(errs):.1f} cm over {len(errs)} steps")
    for size in (64, 128):
        env = SceneGraphObservation(gym.make("Reacher-v5"), instruction="touch the target with the fingertip",
                                    camera="free", image_size=size)
        pixels: dict[str, list[int]] = {}
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            for i, node in enumerate(env.nodes):
                if obs["sg_node_visible"][i]:
                    pixels.setdefault(env.adapter.instance_names[node.instance_id], []).append(int(node.mask.sum()))
            obs, *_ = env.step(env.action_space.sample())
        env.close()
        print(f"Reacher-v5, fitted free camera, {size} px: " + ", ".join(
            f"{k} seen {len(v)}/{steps} steps, median {np.median(v):.0f} px" for k, v in sorted(pixels.items())))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--parts", default="cost,accuracy,offline,third_party")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if "cost" in parts:
        print("| objects | nodes | wrapper ms/step (median) | env step ms | wrapper / env step |")
        print("|---:|---:|---:|---:|---:|")
        for k in (1, 4, 16):
            w, e, n = cost(k, args.steps)
            print(f"| {k} | {n} | {w:.2f} | {e:.2f} | {w / e:.1%} |")
    if "accuracy" in parts:
        print("\n| object | visible node-steps | median centroid error (cm) | 90th percentile (cm) |")
        print("|---|---:|---:|---:|")
        errors = accuracy()
        for name, errs in sorted(errors.items()):
            print(f"| {name} | {len(errs)} | {100 * np.median(errs):.1f} | {100 * np.percentile(errs, 90):.1f} |")
        toy_names = ("pineapple", "apple", "banana", "giraffe", "chicken")
        toys = [e for n, es in errors.items() if n.split("/")[1] in toy_names for e in es]
        print(f"\nall visible toys: median {100 * np.median(toys):.1f} cm over {len(toys)} node-steps; "
              f"all visible objects: median {100 * np.median([e for es in errors.values() for e in es]):.1f} cm")
    if "offline" in parts:
        offline()
    if "third_party" in parts:
        third_party()


if __name__ == "__main__":
    main()
