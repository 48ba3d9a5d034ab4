"""The node-centre estimators of the scene graph side by side: ``SceneGraphConfig.centroid="frame"`` (the current
view's centroid), ``"fused"`` (the centre of the box of every view's points so far) and ``"fused"`` with the
objects' sizes known (``SceneGraphConfig.sizes`` from ``env.unwrapped.object_sizes()``, the models' own: the box
completed to that size on the sides no view bounded), on the same expert episodes of every task, against the
simulator's object centres; and what each costs per step.

    python benchmarks/centroid_fusion.py [--seeds 3] [--image-size 64] [--tasks PineappleBowl,...] [--cost-steps 150]
        [--out leaderboard/diagnostics/centroid_fusion.md]

Accuracy: each episode runs once, behind `SceneGraphObservation` with ``centroid="frame"``; two more `SceneGraph`s,
``centroid="fused"`` without and with the sizes, read the same camera frame after the reset and after every step
(the experts act on the simulator's state, so all see one trajectory). On every step, for every visible node, the
error is the distance from its centroid to the centre of its object's drawn geometry
(``env.unwrapped.object_boxes()``, its world-frame bounding box, whose middle ``benchmarks/scene_graph.py``
measures against). The table gives the median and 90th percentile per task and object over the visible
node-steps, and the fused median over the steps when the object is not held; ``held`` is the share of them with
the object in the gripper (a carried object keeps moving, so its fused points restart often). ``never seen``: how
far the object's box reaches beyond the fused points' box on its least-seen side (the median over the node-steps):
a part that no view has shown, which no fusion of the views alone can place. ``fused restarts``: how often a node
dropped its points (its object moved and no rigid motion of them explained the new view); ``fused moves
tracked``: how often a move in view was tracked instead (`FusedCentres.tracks`). ``sized``: the fused estimator
with the sizes known.

Cost: the graph's own update per step (detection, tracking, crops, centroids) for each estimator, against the task
env's step: over the accuracy episodes (wall time), and in a tabletop scene with 16 toy apples in the start view,
all named by the instruction, at 128x128 (CPU time of the process; each estimator in passes of its own over the
same trajectory, its update right after each env step, as in use: `cost`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402,F401  (registers the envs)
from sg_bench.envs import ALL_IDS, task_name  # noqa: E402
from sg_bench.envs.experts import make_expert  # noqa: E402
from sg_bench.envs.rollout import run_episode  # noqa: E402
from sg_bench.envs.tabletop.many_toys import ManyToysEnv  # noqa: E402
from sg_bench.provenance import provenance  # noqa: E402
from sg_bench.wrappers import SceneGraphObservation  # noqa: E402
from sg_bench.wrappers.scene_graph import env_name, scene_graph_for  # noqa: E402

TASK_KWARGS = {"CleanTable": {"num_toys": 3}}
TARGET_M = 0.03
"""The fused estimator's target: a median error under 3 cm for every object."""
COST_TARGET = 0.10
"""The wrapper's target cost with 16 objects in view: under this share of the env step."""


class Record:
    """Per task and object: each visible node-step's errors (frame, fused, fused with sizes), whether the object
    was held, and how far the object reaches beyond the fused points on its least-seen side."""

    def __init__(self):
        self.errors: dict[tuple[str, str], list[tuple[float, float, bool, float, float]]] = defaultdict(list)
        self.graph_s = {"frame": 0.0, "fused": 0.0, "sized": 0.0}
        self.env_s = 0.0
        self.steps = 0
        self.restarts = defaultdict(int)
        self.tracked = defaultdict(int)


def episode(env: SceneGraphObservation, fused_graph, sized_graph, seed: int, record: Record, task: str) -> bool:
    """One expert episode; the three graphs' node errors go into `record`. Returns the episode's success."""
    base = env.unwrapped
    names = base.object_names
    timed = {"frame": 0.0}
    update = env.graph.update

    def frame_update(frame):
        t0 = time.perf_counter()
        out = update(frame)
        timed["frame"] += time.perf_counter() - t0
        return out

    env.graph.update = frame_update

    def observe(obs):
        frame = env.adapter.read(env.env, obs)
        t0 = time.perf_counter()
        fused_graph.update(frame)
        t1 = time.perf_counter()
        sized_graph.update(frame)
        record.graph_s["fused"] += t1 - t0
        record.graph_s["sized"] += time.perf_counter() - t1
        boxes = base.object_boxes()
        fused_by_id = {n.instance_id: k for k, n in enumerate(fused_graph.nodes) if n.visible}
        sized = {n.instance_id: n.centroid for n in sized_graph.nodes if n.visible}
        for i in np.flatnonzero(obs["sg_node_visible"]):
            node = env.nodes[i]
            k = fused_by_id.get(node.instance_id)
            if k is None:  # identities come from the simulator's instance ids: both graphs see the same nodes
                raise RuntimeError(f"{task}: the fused graph has no visible node for instance {node.instance_id}")
            lo, hi = boxes[node.instance_id - 1]
            truth = (lo + hi) / 2
            name = names[node.instance_id]
            f = fused_graph.fused
            # how far the object reaches beyond the fused points on its least-seen side (0 once seen all round)
            unseen = np.nanmax(np.maximum(np.r_[f.lo[k] - lo, hi - f.hi[k]], 0.0), initial=0.0)
            record.errors[(task, name)].append((float(np.linalg.norm(obs["sg_node_centroid"][i] - truth)),
                                                float(np.linalg.norm(fused_graph.nodes[k].centroid - truth)),
                                                bool(base.holding(name)), float(unseen),
                                                float(np.linalg.norm(sized[node.instance_id] - truth))))

    def on_reset(obs, info):
        fused_graph.reset()
        sized_graph.reset()
        observe(obs)

    try:
        rec = run_episode(env, make_expert(env), seed, on_reset=on_reset, on_step=lambda step: observe(step.next_obs))
    finally:
        env.graph.update = update
    for node_index, n in enumerate(fused_graph.nodes):
        record.restarts[(task, names[n.instance_id])] += int(fused_graph.fused.restarts[node_index])
        record.tracked[(task, names[n.instance_id])] += int(fused_graph.fused.tracked[node_index])
    record.graph_s["frame"] += timed["frame"]
    record.env_s += rec.env_s
    record.steps += rec.steps + 1
    return rec.success


def accuracy(tasks: list[str], seeds: range, image_size: int) -> dict[str, Record]:
    out = {}
    for env_id in tasks:
        task = task_name(env_id)
        env = SceneGraphObservation(gym.make(env_id, image_size=image_size, **TASK_KWARGS.get(task, {})))
        fused_graph = scene_graph_for(env.adapter, replace(env.config, centroid="fused"), env_name(env))
        sized_graph = scene_graph_for(env.adapter, replace(env.config, centroid="fused",
                                                           sizes=env.unwrapped.object_sizes()), env_name(env))
        record = out[task] = Record()
        t0 = time.time()
        wins = sum(episode(env, fused_graph, sized_graph, seed, record, task) for seed in seeds)
        env.close()
        print(f"  {task}: {len(seeds)} episodes ({wins} succeeded), {record.steps} steps, {time.time() - t0:.0f} s",
              flush=True)
    return out


def cost(steps: int, num_toys: int = 16, image_size: int = 128) -> dict[str, float]:
    """CPU ms per step of the env step and of each estimator's graph update (adapter read included) in the
    many-toys scene, the wrist camera swaying sideways (every view new, the toys in view). Each estimator has
    passes of its own over the same trajectory (same seed and actions), its update right after each env step as
    in use (a second update after the same step would find the caches warm); the passes run in the order frame,
    fused, sized, sized, fused, frame, and each estimator's share is of the env steps of its own passes."""
    out = {}
    for m in ("frame", "fused", "sized", "sized", "fused", "frame"):
        env = ManyToysEnv(num_toys=num_toys, image_size=image_size)
        kw = {"centroid": "fused", "sizes": env.object_sizes()} if m == "sized" else {"centroid": m}
        w = SceneGraphObservation(env, max_nodes=num_toys, **kw)
        obs, _ = env.reset(seed=0)
        w.graph.reset()
        w._update(obs)
        action = np.zeros(env.action_space.shape, np.float32)
        action[-1] = -1.0
        env_s = graph_s = 0.0
        for t in range(steps):
            action[1] = 0.15 * np.sin(2 * np.pi * t / 60)
            t0 = time.process_time()
            obs, *_ = env.step(action)
            t1 = time.process_time()
            w._update(obs)
            env_s, graph_s = env_s + t1 - t0, graph_s + time.process_time() - t1
        nodes = int(np.sum([n.visible for n in w.nodes]))
        env.close()
        if nodes != num_toys:
            raise SystemExit(f"the cost scene should show {num_toys} nodes to every estimator, {m} saw {nodes}")
        e, g = out.get(m, (0.0, 0.0))
        out[m] = (e + env_s, g + graph_s)
    res = {m: 1e3 * g / (2 * steps) for m, (_, g) in out.items()}
    res.update({f"{m}_env": 1e3 * e / (2 * steps) for m, (e, _) in out.items()})
    res["env"] = float(np.mean([res[f"{m}_env"] for m in out]))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="expert episodes per task (seeds 0..N-1)")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--tasks", default="", help="comma-separated task names (default: all seven)")
    ap.add_argument("--cost-steps", type=int, default=150, help="steps of the 16-object cost scene (0: skip)")
    ap.add_argument("--out", default="", help="also write the report to this markdown file, with its provenance")
    args = ap.parse_args()
    tasks = [i for i in ALL_IDS if not args.tasks or task_name(i) in args.tasks.split(",")]
    seeds = range(args.seeds)
    lines = []

    def say(line: str = "") -> None:
        print(line, flush=True)
        lines.append(line)

    say(f"expert episodes, seeds {seeds.start}-{seeds.stop - 1}, {args.image_size}x{args.image_size}, "
        f"CleanTable with num_toys=3; error: centroid to the object's centre (cm)")
    records = accuracy(tasks, seeds, args.image_size)
    say()
    say("| task | object | visible node-steps | held | frame median | frame p90 | fused median | fused p90 | "
        "fused median, not held | never seen | fused restarts | fused moves tracked | sized median | sized p90 |")
    say("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    missed = {"fused": [], "sized": []}
    for task, record in records.items():
        for (_, name), rows in sorted(record.errors.items()):
            e = np.array(rows)
            med = np.median(e[:, :2], axis=0) * 100
            p90 = np.percentile(e[:, :2], 90, axis=0) * 100
            free = e[e[:, 2] == 0, 1]
            free_med = f"{np.median(free) * 100:.1f}" if len(free) else "-"
            say(f"| {task} | {name} | {len(e)} | {e[:, 2].mean():.0%} | {med[0]:.1f} | {p90[0]:.1f} | "
                f"{med[1]:.1f} | {p90[1]:.1f} | {free_med} | {np.median(e[:, 3]) * 100:.1f} | "
                f"{record.restarts[(task, name)]} | {record.tracked[(task, name)]} | "
                f"{np.median(e[:, 4]) * 100:.1f} | {np.percentile(e[:, 4], 90) * 100:.1f} |")
            for col, key in ((1, "fused"), (4, "sized")):
                if np.median(e[:, col]) >= TARGET_M:
                    missed[key].append(f"{task}/{name} ({np.median(e[:, col]) * 100:.1f} cm)")
    say()
    for key, label in (("fused", "fused"), ("sized", "fused with the sizes known")):
        say(f"{label}: median under {TARGET_M * 100:.0f} cm for "
            + ("every object" if not missed[key] else "all but " + ", ".join(missed[key])))
    say()
    say("| task | env step ms | frame graph ms | frame / env | fused graph ms | fused / env | sized graph ms | "
        "sized / env |")
    say("|---|---:|---:|---:|---:|---:|---:|---:|")
    for task, r in records.items():
        env_ms, fr, fu, sz = (1e3 * v / r.steps for v in (r.env_s, r.graph_s["frame"], r.graph_s["fused"],
                                                          r.graph_s["sized"]))
        say(f"| {task} | {env_ms:.2f} | {fr:.2f} | {fr / env_ms:.1%} | {fu:.2f} | {fu / env_ms:.1%} | {sz:.2f} | "
            f"{sz / env_ms:.1%} |")
    if args.cost_steps:
        c = cost(args.cost_steps)
        say()
        share = {m: c[m] / c[f"{m}_env"] for m in ("frame", "fused", "sized")}
        say(f"16 toys in view, 128x128, {args.cost_steps} steps a pass, two passes each, CPU time: env step "
            f"{c['env']:.2f} ms; frame {c['frame']:.2f} ms ({share['frame']:.1%} of the env step); fused "
            f"{c['fused']:.2f} ms ({share['fused']:.1%}); with the sizes known {c['sized']:.2f} ms "
            f"({share['sized']:.1%}); target: under {COST_TARGET:.0%}")
    if args.out:
        prov = provenance()
        head = ["# Node centres: the frame and fused estimators on expert episodes", "",
                f"Written by `python benchmarks/centroid_fusion.py {' '.join(sys.argv[1:])}` at commit "
                f"{prov['git_commit'][:10]}{' (dirty)' if prov['git_dirty'] else ''} on {prov['machine']}, "
                f"{time.strftime('%Y-%m-%d')}. Do not edit by hand; the columns are explained in the script's "
                "docstring.", ""]
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(head + lines) + "\n")


if __name__ == "__main__":
    main()
