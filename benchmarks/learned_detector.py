"""A detector that does not read the simulator: trained on a task's own frames, measured against the simulator.

    python benchmarks/learned_detector.py [--store STORE] [--segmenter PT] [--third-party Reacher-v5 | none]
        [--third-party-size 96] [--steps 1500]
        [--out leaderboard/diagnostics/learned_detector]

For an sg_bench store (default: the quick tier's PineappleBowl demos, which ``--store`` names): `train_segmenter`
fits the small U-Net on the camera frames of the first 150 demos and their instance segmentation (or
``--segmenter`` names one it fitted so, and only the measurement runs), then on the last 20 demos (never trained
on) it measures, per object, the detection recall and precision (a frame's predicted mask detects the object at
IoU >= 0.5) and the mean IoU of the matches, beside the oracle detector (the simulator's own masks: 1 by
definition). The graph is then built over the same held-out frames twice, with the oracle detector and with the
learned one (which reports no instance ids, so nodes are tracked by reprojection), and compared per entity and
step: how often the learned graph has a visible node where the oracle's has one, the distance between their
centres, and how many more nodes it opened than the oracle's (identity breaks).

For a third-party MuJoCo env (``--third-party``, default Reacher-v5 with its free camera): the same, with frames
gathered through the wrapper's own adapter over seeded random actions (training episodes 0-29, measured on 30-39).
Finally one episode of that env runs through ``SceneGraphObservation(detector=LearnedDetector(...))``.
``--third-party none`` leaves this part out.

Writes ``results.json`` (everything, with command, commit and machine) and ``README.md`` (the tables).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import sg_bench  # noqa: E402,F401
from sg_bench.data.graph_cache import frames_from_store  # noqa: E402
from sg_bench.data.store import EpisodeStore, StoreError  # noqa: E402
from sg_bench.wrappers import SceneGraphObservation  # noqa: E402
from sg_bench.wrappers.graph_core import SceneGraph, SceneGraphConfig  # noqa: E402
from sg_bench.wrappers.perception.frame import CameraFrame  # noqa: E402
from sg_bench.wrappers.perception.segmenter import (  # noqa: E402
    LearnedDetector,
    detection_quality,
    train_segmenter,
)


def graph_agreement(store_path, names, detector) -> dict:
    """The learned graph against the oracle's over the stored frames of episodes `names`."""
    store = EpisodeStore(store_path)
    env = gym.make(store.meta["env_id"], image_size=int(store.meta["image_size"]))
    wrapper = SceneGraphObservation(env)
    adapter, cam = wrapper.adapter, wrapper.adapter.camera
    oracle = SceneGraph(adapter.instruction, adapter.vocabulary, SceneGraphConfig(), warn_each_entity=False)
    learned = SceneGraph(adapter.instruction, adapter.vocabulary, SceneGraphConfig(tracker="reprojection"),
                         detector=detector, warn_each_entity=False)
    seen_both, seen_oracle, dist, extra = 0, 0, [], []
    for name in names:
        frames = {k: store.read_array(name, f"{cam}_{k}") for k in ("rgb", "depth", "segmentation", "intrinsics",
                                                                    "extrinsics")}
        oracle.reset()
        learned.reset()
        for t in range(len(frames["rgb"])):
            frame = CameraFrame(frames["rgb"][t], frames["depth"][t], frames["intrinsics"][t],
                                frames["extrinsics"][t], adapter.max_depth, frames["segmentation"][t],
                                adapter.instance_names)
            a, _ = oracle.update(frame)
            b, _ = learned.update(CameraFrame(frame.rgb, frame.depth, frame.intrinsics, frame.extrinsics,
                                              frame.max_depth))  # no segmentation for the learned detector
            for e in range(len(oracle.entities)):
                va = np.flatnonzero((a["sg_node_entity"] == e) & (a["sg_node_visible"] > 0))
                vb = np.flatnonzero((b["sg_node_entity"] == e) & (b["sg_node_visible"] > 0))
                if len(va):
                    seen_oracle += 1
                    if len(vb):
                        seen_both += 1
                        dist.append(float(np.linalg.norm(a["sg_node_centroid"][va[0]] - b["sg_node_centroid"][vb[0]])))
        extra.append(int(b["sg_node_mask"].sum()) - int(a["sg_node_mask"].sum()))
    wrapper.close()
    return {"visible_where_oracle_visible": seen_both / max(seen_oracle, 1),
            "centre_distance_cm_median": 100 * float(np.median(dist)) if dist else None,
            "centre_distance_cm_p90": 100 * float(np.percentile(dist, 90)) if dist else None,
            "extra_nodes_per_episode_mean": float(np.mean(extra)), "episodes": len(names)}


def env_frames(env_id: str, instruction: str, seeds: range, steps: int, size: int):
    """Frames of a third-party env through the wrapper's adapter, under seeded random actions."""
    env = SceneGraphObservation(gym.make(env_id), instruction=instruction, camera="free", image_size=size)
    rgb, seg = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(steps):
            frame = env.adapter.read(env.env, obs.get("observation", obs))
            rgb.append(frame.rgb.copy())
            seg.append(frame.segmentation.copy())
            obs, *_ = env.step(env.action_space.sample())
    names = dict(env.adapter.instance_names)
    env.close()
    return np.stack(rgb), np.stack(seg), names


def _rows(quality: dict) -> list[str]:
    lines = ["| object | frames present | recall | precision | mean IoU of matches | oracle recall / precision |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, q in quality.items():
        f = [f"{q[k]:.2f}" if q[k] is not None else "-" for k in ("recall", "precision", "mean_iou_matched")]
        lines.append(f"| {name} | {q['frames_present']} | {' | '.join(f)} | 1.00 / 1.00 |")
    return lines


def third_party(env_id: str, instruction: str, size: int, steps: int, out: Path) -> dict:
    """Train a segmenter on a third-party env's frames, measure it on others and run it through the wrapper."""
    rgb, seg, names = env_frames(env_id, instruction, range(40), 50, size)
    n_train = 30 * 50
    info = train_segmenter(rgb[:n_train], seg[:n_train], names, out / "segmenter_third_party.pt", steps=steps)
    det = LearnedDetector(out / "segmenter_third_party.pt")
    quality = detection_quality(det, rgb[n_train:], seg[n_train:], names)
    env = SceneGraphObservation(gym.make(env_id), instruction=instruction, camera="free", image_size=size,
                                detector=det)
    env.reset(seed=100_000)
    nodes = []
    for _ in range(50):
        obs, *_ = env.step(env.action_space.sample())
        nodes.append(int(obs["sg_node_visible"].sum()))
    env.close()
    return {"env_id": env_id, "instruction": instruction, "train": info, "quality": quality,
            "wrapper_visible_nodes_per_step_mean": float(np.mean(nodes))}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", default="runs/speed/PineappleBowl/data")
    p.add_argument("--segmenter", default=None,
                   help="measure this trained segmenter (a .pt of train_segmenter) instead of training one; it "
                        "must have been trained on the store's first demos, which the measurement leaves out")
    p.add_argument("--third-party", default="Reacher-v5", help="a gymnasium MuJoCo env id, or 'none' to skip it")
    p.add_argument("--instruction", default="move the fingertip to the target")
    p.add_argument("--third-party-size", type=int, default=96, help="the third-party env's render size")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--out", default="leaderboard/diagnostics/learned_detector")
    args = p.parse_args()
    out = Path(args.out)
    try:
        names = EpisodeStore(args.store).episodes()
    except StoreError as exc:
        print(f"--store {args.store}: {exc}", file=sys.stderr)
        return 2
    if len(names) < 40:
        print(f"{args.store} holds {len(names)} demos; give a store of 40 or more", file=sys.stderr)
        return 2
    seg_path = Path(args.segmenter) if args.segmenter else out / "segmenter.pt"
    if args.segmenter and not (seg_path.is_file() and seg_path.with_suffix(".json").is_file()):
        print(f"--segmenter {seg_path}: give a segmenter file that train_segmenter wrote (with its .json beside it)",
              file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    train_eps, test_eps = slice(0, min(150, len(names) - 20)), slice(len(names) - 20, len(names))
    task = EpisodeStore(args.store).meta["env_id"]
    if args.segmenter:
        info = json.loads(seg_path.with_suffix(".json").read_text()) | {"from": str(seg_path)}
    else:
        rgb, seg, inst = frames_from_store(args.store, episodes=train_eps)
        info = train_segmenter(rgb, seg, inst, seg_path, steps=args.steps)
    det = LearnedDetector(seg_path)
    rgb_t, seg_t, inst_t = frames_from_store(args.store, episodes=test_eps)
    result = {"task": task, "train": info, "quality": detection_quality(det, rgb_t, seg_t, inst_t),
              "graph": graph_agreement(args.store, names[test_eps], det)}
    if args.third_party != "none":
        result["third_party"] = third_party(args.third_party, args.instruction, args.third_party_size, args.steps,
                                            out)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    result |= {"command": " ".join(["python", *sys.argv]), "git_commit": commit, "machine": platform.node()}
    (out / "results.json").write_text(json.dumps(result, indent=1))
    lines = readme(result, train_eps, commit)
    (out / "README.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


def readme(result: dict, train_eps: slice, commit: str) -> list[str]:
    task, info, g, tp = result["task"], result["train"], result["graph"], result.get("third_party")
    trained = f"trained on {info['frames']} frames of demos {train_eps.start}-{train_eps.stop - 1}"
    if "from" in info:  # measured only: the training ran before, in this script without --segmenter
        trained = f"`{info['from']}` ({trained} by this script without `--segmenter`; its .json says how)"
    title = f"{task}, {tp['env_id']}" if tp else task
    lines = [f"# A learned detector against the simulator's segmentation ({title})", "",
             f"Written by `{result['command']}` at commit {commit[:10]} on {result['machine']}. Do not edit by hand.",
             "", f"## {task}: {trained} ({info['steps']} steps, {info['cpu_s']:.0f} CPU-s), measured on the last 20 "
             "demos", "", *_rows(result["quality"]), "",
             f"The graph over those 20 demos with the learned detector (tracked by reprojection) against the oracle's: "
             f"a visible node where the oracle's graph has one in {100 * g['visible_where_oracle_visible']:.0f} % of "
             f"entity-steps; their centres {g['centre_distance_cm_median']:.1f} cm apart (median; 90th percentile "
             f"{g['centre_distance_cm_p90']:.1f} cm); {g['extra_nodes_per_episode_mean']:+.1f} nodes per episode "
             "against the oracle's.", ""]
    if tp:
        lines += [f"## {tp['env_id']} (free camera, random actions): trained on {tp['train']['frames']} frames "
                  f"({tp['train']['cpu_s']:.0f} CPU-s), measured on 500 others", "", *_rows(tp["quality"]), "",
                  "Through `SceneGraphObservation(detector=LearnedDetector(...))`: "
                  f"{tp['wrapper_visible_nodes_per_step_mean']:.2f} visible nodes per step over 50 steps, without the "
                  "simulator's segmentation.", ""]
    return lines


if __name__ == "__main__":
    sys.exit(main())
