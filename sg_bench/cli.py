"""The ``sg-bench`` command line.

Commands:
    list                      the registered task ids with their subtasks and episode limits
    rollout [--env ID] ...    run the scripted expert and write a video of what the wrist camera sees (default job)
    expert-eval [--env ID]    expert success over many seeds, written incrementally to a JSON-lines file
    collect --env ID --episodes N --out DIR
                              expert demos into a crash-safe, resumable zarr episode store
    export-lerobot DATASET OUT  the successful demos as a LeRobotDataset (v3.0, what lerobot >= 0.4 reads)
    inspect DATASET           episodes, steps, success, size and a strip of frames of a stored dataset
    train --method M --data DATASET --tier quick --out DIR
                              train an agent from an episode store (resumable; loss CSV/PNG, EMA snapshots)
    evaluate --checkpoint C | --expert K --env ID --episodes N
                              one result row per episode (seeds 100000 + k), for the leaderboard
    sweep --tier T --tasks all --methods all --seeds S
                              the benchmark grid, resumable (in-process, or on Ray with --ray-address / --ray local)
    leaderboard               rebuild leaderboard/ (tables, stacked bars, README) from the results alone
    view [ENV]                an expert rollout through SceneGraphObservation: boxes, node colours and a top-down
                              map of remembered centroids, as a video or a PNG strip (any MuJoCo env with
                              --instruction: seeded random actions)

Env ids may leave out the ``sg_bench/`` prefix (``PineappleBowl-v0``). Errors sg_bench raises on purpose
(`sg_bench.errors.SgBenchError`: a bad argument or kwarg, a missing or damaged file or store) end the command
with a one-line message and exit 2 (3 for an episode store that cannot be used as asked); anything else is a bug
and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sg_bench.argtypes import non_negative_int, parse_kwargs, positive_int
from sg_bench.bench.commands import (add_demo, add_evaluate, add_leaderboard, add_sweep, run_demo, run_evaluate,
                                     run_leaderboard, run_sweep)
from sg_bench.envs import resolve_env_id
from sg_bench.errors import ConfigError, SgBenchError, UnknownEnvError
from sg_bench.provenance import provenance
from sg_bench.tiers import TIER_NAMES

DEFAULT_ENV = "sg_bench/PineappleBowl-v0"


def env_id(text: str) -> str:
    """argparse type: a registered env id, the ``sg_bench/`` prefix optional (`resolve_env_id`)."""
    try:
        return resolve_env_id(text)
    except UnknownEnvError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def env_id_or_all(text: str) -> str:
    return text if text == "all" else env_id(text)


def cmd_list(args) -> int:
    import gymnasium as gym

    from sg_bench.envs import ALL_IDS

    for env_id in ALL_IDS:
        spec = gym.spec(env_id)
        env = gym.make(env_id, obs_mode="state")
        names = env.unwrapped.subtask_names
        print(f"{env_id:32s} max_steps={spec.max_episode_steps:<5d} subtasks={', '.join(names)}")
        env.close()
    return 0


def cmd_rollout(args) -> int:
    """The main job: expert episodes written as one video of the first camera, with a progress bar."""
    import gymnasium as gym
    import imageio.v2 as imageio
    import numpy as np
    from tqdm import tqdm

    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode

    kwargs = parse_kwargs(args.kwarg)
    out = Path(args.out)
    bar = tqdm(total=args.episodes, unit="episode", desc=args.env, disable=args.quiet, dynamic_ncols=True)
    try:
        bar.set_postfix_str("building the env")
        env = gym.make(args.env, image_size=args.size, render_mode="rgb_array", **kwargs)
        expert = make_expert(env)
        out.parent.mkdir(parents=True, exist_ok=True)
        cam = env.unwrapped.camera_names[0]
        frames = 0
        with imageio.get_writer(out, fps=int(env.unwrapped.control_hz), macro_block_size=1) as video:
            for ep in range(args.episodes):
                seed = args.seed + ep

                def record(t, obs, info, seed=seed):
                    frame = obs[f"{cam}_rgb"]
                    if args.overview:
                        frame = np.concatenate([frame, env.render()], axis=1)
                    video.append_data(frame)
                    bar.set_postfix_str(f"seed {seed}, step {t + 1}", refresh=False)
                    bar.update(0)  # redraws at most every 0.1 s

                rec = run_episode(env, expert, seed, before_step=record)
                frames += rec.steps
                bar.update(1)
                tqdm.write(f"episode {ep}: seed={seed} steps={rec.steps} success={rec.success} "
                           f"subtasks={rec.subtasks_completed}/{len(rec.subtask_names)}")
        env.close()
    finally:
        bar.close()
    print(f"wrote {out} ({frames} frames of the {cam} camera)")
    return 0


def cmd_expert_eval(args) -> int:
    """Resumable: one JSON line per (env, kwargs, seed, expert revision); a rerun skips the rows already in the
    file, and a revised expert (`expert_revision`) is measured afresh."""
    import gymnasium as gym
    from tqdm import tqdm

    from sg_bench.envs import ALL_IDS
    from sg_bench.envs.experts import expert_revision, make_expert
    from sg_bench.envs.rollout import run_episode

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        for row in _read_rows(out):  # a line cut short by a killed run is redone
            done.add((row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True), row["seed"],
                      row.get("expert_revision", 1)))
    kwargs = parse_kwargs(args.kwarg)
    env_ids = ALL_IDS if args.env == "all" else [args.env]
    meta = provenance()  # commit, dirty flag, machine, versions: as every results row records them
    if out.exists() and out.stat().st_size and not out.read_bytes().endswith(b"\n"):
        with out.open("a") as f:
            f.write("\n")  # close a line cut short by a killed run, so new rows start on their own line
    with out.open("a") as f:
        for env_id in env_ids:
            env = gym.make(env_id, obs_mode="state", **kwargs)
            expert, revision = make_expert(env), expert_revision(env_id)
            key = json.dumps(kwargs, sort_keys=True)
            todo = [s for s in range(args.seed, args.seed + args.episodes) if (env_id, key, s, revision) not in done]
            for seed in tqdm(todo, desc=env_id, disable=args.quiet):
                rec = run_episode(env, expert, seed)
                info = rec.final_info
                row = {"env_id": env_id, "env_kwargs": kwargs, "expert_revision": revision, "seed": seed,
                       "steps": rec.steps,
                       "success": bool(info["is_success"]), "subtasks_completed": int(info["subtasks_completed"]),
                       "subtask_success": [bool(x) for x in info["subtask_success"]],
                       "wall_s": round(rec.wall_s, 3), **meta}
                f.write(json.dumps(row) + "\n")
                f.flush()
            env.close()
    _print_expert_summary(out)
    return 0


def cmd_memory_demand(args) -> int:
    """Resumable: one JSON line per (env, scenario, knowledge, seed); a rerun skips the rows already in the file."""
    from tqdm import tqdm

    from sg_bench.envs import ALL_IDS
    from sg_bench.envs.experts import KNOWLEDGE
    from sg_bench.envs.experts.memory_demand import markdown_table, row_key, run, summarise

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = {row_key(r) for r in _read_rows(out)} if out.exists() else set()
    if out.exists() and out.stat().st_size and not out.read_bytes().endswith(b"\n"):
        with out.open("a") as f:
            f.write("\n")  # close a line cut short by a killed run
    env_ids = ALL_IDS if args.env == "all" else [args.env]
    kwargs = parse_kwargs(args.kwarg) if args.kwarg else None
    levels = KNOWLEDGE if args.knowledge == "all" else (args.knowledge,)
    meta = provenance()  # commit, dirty flag, machine, versions: as every results row records them
    progress = None if args.quiet else (lambda todo, desc: tqdm(todo, desc=desc))
    with out.open("a") as f:
        for row in run(env_ids, kwargs, range(args.seed, args.seed + args.episodes), levels, done, progress):
            f.write(json.dumps({**row, **meta}) + "\n")
            f.flush()
    print(markdown_table(summarise(_read_rows(out))))
    return 0


class RandomActions:
    """Uniform actions from the env's action space, seeded by `seed` at each reset: what `view` drives a
    third-party env with (it has no scripted expert)."""

    def __init__(self, space, seed: int):
        self.space, self.seed = space, seed

    def reset(self) -> None:
        self.space.seed(self.seed)

    def act(self, obs=None, info=None):
        return self.space.sample()


def cmd_view(args) -> int:
    """An episode through SceneGraphObservation: an sg_bench task with its expert, or any MuJoCo env (wrapped as
    the wrapper wraps it: `--instruction`, `--camera`, default the free camera) with seeded random actions."""
    import gymnasium as gym
    import imageio.v2 as imageio
    import numpy as np

    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode
    from sg_bench.wrappers import SceneGraphObservation
    from sg_bench.wrappers.visualize import graph_frame

    kwargs = parse_kwargs(args.kwarg)
    ours = args.env.startswith("sg_bench/")
    if not ours and not args.instruction:
        raise ConfigError(f"{args.env} is not an sg_bench task, so it brings no instruction and no expert: pass "
                          "--instruction 'what the task is about' (its words pick the bodies to track) and "
                          "optionally --camera NAME (default: the free camera); random actions drive it")
    base = gym.make(args.env, image_size=args.size, **kwargs) if ours else gym.make(args.env, **kwargs)
    try:  # the wrapper checks its arguments (camera, instruction) at construction with ValueErrors that say why
        env = SceneGraphObservation(base, args.instruction, camera=args.camera, memory=not args.no_memory) if ours \
            else SceneGraphObservation(base, args.instruction, camera=args.camera or "free",
                                       memory=not args.no_memory, image_size=args.size)
    except ValueError as exc:
        raise ConfigError(f"SceneGraphObservation on {args.env}: {exc}") from exc
    if not env.graph.has_entities:
        raise ConfigError(env.graph.no_entity_message(env.adapter.vocabulary))
    if ours:
        policy, bounds = make_expert(env), {}
    else:
        policy = RandomActions(env.action_space, args.seed)
        model = getattr(env.unwrapped, "model", None)
        bounds = {}
        if model is not None:  # the top-down map spans the model's extent around its centre
            c, r = model.stat.center, float(model.stat.extent)
            bounds = {"bounds": ((c[0] - r, c[0] + r), (c[1] - r, c[1] + r))}
    has_limit = bool(env.spec and env.spec.max_episode_steps)
    frames = []

    def picture(obs):
        frame = env.adapter.read(env.env, obs)  # the camera frame the graph was built from
        frames.append(graph_frame(frame.rgb, obs, frame.extrinsics[:3, 3], **bounds))

    rec = run_episode(env, policy, args.seed, on_reset=lambda obs, info: picture(obs),
                      on_step=lambda step: picture(step.next_obs),
                      max_steps=args.max_steps or (None if has_limit else 300))
    info, steps = rec.final_info, rec.steps
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        picks = np.linspace(0, len(frames) - 1, min(args.strip, len(frames))).astype(int)
        imageio.imwrite(out, np.concatenate([frames[i] for i in picks], axis=0))
    else:
        fps = env.metadata.get("render_fps") or 15
        imageio.mimwrite(out, frames, fps=int(fps), macro_block_size=1)
    legend = ", ".join(f"node {i}: {env.adapter.instance_names.get(n.instance_id, env.entities[n.entity])}"
                       for i, n in enumerate(env.nodes))
    outcome = f"success={info['is_success']}" if "is_success" in info else "random actions"
    print(f"wrote {out}: {steps} steps, entities {env.entities}; {legend or 'no nodes'}; {outcome}")
    env.close()
    return 0


def cmd_collect(args) -> int:
    import os

    from sg_bench.data.collect import collect, default_episodes

    episodes = default_episodes(args.env) if args.episodes is None else args.episodes
    workers = args.workers or os.cpu_count() or 1
    summary = collect(args.env, episodes, args.out, seed=args.seed, workers=workers,
                      env_kwargs=parse_kwargs(args.kwarg), image_size=args.size, overwrite=args.overwrite,
                      progress=not args.quiet, action_noise=args.action_noise)
    if summary["took_over_lock"]:
        old = summary["took_over_lock"]
        print(f"took over the lock left by pid {old.get('pid')} on {old.get('host')} (no longer running)")
    print(f"{args.out}: {summary['episodes']} demos ({summary['new_episodes']} new), {summary['failures']} failures "
          f"kept apart ({summary['new_failures']} new), {summary['steps']} steps, {summary['bytes'] / 2**20:.1f} MiB"
          + (f"; removed {summary['removed_in_flight']} half-written episode(s) of a killed run"
             if summary["removed_in_flight"] else ""))
    return 0


def cmd_inspect(args) -> int:
    """Summary, then a check: by default the structure (metadata, arrays, chunk files; nothing decoded), with
    --verify every chunk decoded against its checksum. Exit 1 when something is damaged."""
    import imageio.v2 as imageio
    import numpy as np
    from tqdm import tqdm

    from sg_bench.data.store import EpisodeStore, StoreError

    with EpisodeStore(args.dataset, mode="a" if args.quarantine else "r") as store:
        s = store.summary()
        meta = store.meta
        print(f"{args.dataset}: {meta.get('env_id')} {meta.get('env_kwargs')} image {meta.get('image_size')} "
              f"(sg_bench {meta.get('package_version')}, commit {str(meta.get('git_commit'))[:10]})")
        print(f"  demos {s['episodes']}, failures {s['failures']} (success rate {s['success_rate']:.1%}), "
              f"steps {s['steps']}, {s['bytes'] / 2**20:.1f} MiB on disk, "
              f"{s['bytes'] / max(s['steps'], 1) / 1024:.1f} KiB/step"
              + (f", {s['in_flight']} half-written" if s["in_flight"] else "")
              + (f", {s['quarantined']} quarantined" if s["quarantined"] else ""))
        try:
            print(f"  fingerprint {store.fingerprint()} (metadata, episodes and every chunk's checksum; the "
                  "leaderboard names stores by it)")
        except StoreError:
            print("  fingerprint: none while an episode's metadata is damaged (listed below)")
        for split in ("episodes", "failures"):
            if store.strays(split):
                print(f"  skipped in {split}/ (not episodes, never read or counted): {store.strays(split)}")
        with tqdm(total=s["episodes"] + s["failures"], desc="verify", unit="episode", leave=False,
                  disable=not args.verify) as bar:
            damage = store.verify(read_data=args.verify, progress=lambda done, total: bar.update(1))
        damaged: dict[tuple[str, str], list[str]] = {}
        for d in damage:
            damaged.setdefault((d.split, d.episode), []).append(str(d))
        if not damage:
            print(f"  data of {s['episodes'] + s['failures']} episode(s) ok (every chunk decoded and checksummed)"
                  if args.verify else
                  f"  structure of {s['episodes'] + s['failures']} episode(s) ok (metadata, arrays and chunk files; "
                  "no data decoded: --verify reads every chunk and checks its checksum)")
        else:
            print(f"  {len(damaged)} damaged episode(s):")
            for line in damage:
                print(f"    {line}")
            if args.quarantine:
                for (split, name), reasons in damaged.items():
                    store.quarantine(name, split, reasons)
                print(f"  moved {len(damaged)} damaged episode(s) to {store.path / 'quarantine'}; rerun "
                      "`sg-bench collect` with the same arguments to collect their seeds again")
            else:
                print(f"  move them aside with `sg-bench inspect {args.dataset} --verify --quarantine`, then rerun "
                      "`sg-bench collect` with the same arguments to collect their seeds again")
        names = [n for n in store.episodes() if ("episodes", n) not in damaged]
        if args.strip and names:
            key = next((k for k in store.array_keys(names[0]) if k.endswith("_rgb")), None)
            if key:
                rows = []
                for name in names[: args.episodes]:
                    frames = store.read_array(name, key)
                    picks = np.linspace(0, len(frames) - 1, args.frames).astype(int)
                    rows.append(np.concatenate(list(frames[picks]), axis=1))
                imageio.imwrite(args.strip, np.concatenate(rows, axis=0))
                print(f"  wrote {args.strip}: {args.frames} {key} frames of {len(rows)} episode(s)")
    return 1 if damage else 0


def cmd_train(args) -> int:
    from sg_bench.agents.train import train_command  # torch: only this verb needs it

    return train_command(args)


def cmd_export_lerobot(args) -> int:
    from sg_bench.data.lerobot import VideoOptions, export_lerobot  # pyarrow, pandas: only this verb needs them

    out = export_lerobot(args.dataset, args.out, task=args.task, overwrite=args.overwrite,
                         codebase_version=args.codebase_version, video=VideoOptions(args.pix_fmt, args.crf),
                         progress=not args.quiet)
    info = json.loads((out / "meta" / "info.json").read_text())
    cameras = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    print(f"wrote {out}: {info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} fps, "
          f"cameras {cameras} (LeRobotDataset {info['codebase_version']})")
    return 0


def _read_rows(path: Path) -> list[dict]:
    """The complete JSON lines of a results file (a line cut short by a killed run is skipped)."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _print_expert_summary(path: Path) -> None:
    """Per (env, kwargs): the rows of the current expert revision (older revisions are kept in the file)."""
    from sg_bench.envs.experts import current_revision

    rows = current_revision(_read_rows(path))
    groups: dict[tuple, list] = {}
    for row in rows:
        groups.setdefault((row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True)), []).append(row)
    print(f"{'env':32s} {'kwargs':18s} {'episodes':>8s} {'success':>8s} {'mean steps':>10s} {'max steps':>9s}")
    for (env_id, kw), rs in sorted(groups.items()):
        succ = sum(r["success"] for r in rs) / len(rs)
        steps = [r["steps"] for r in rs]
        print(f"{env_id:32s} {kw:18s} {len(rs):8d} {succ:8.1%} {sum(steps) / len(steps):10.1f} {max(steps):9d}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sg-bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("list", help="list the registered tasks").set_defaults(func=cmd_list)

    p = sub.add_parser("rollout", help="roll out the scripted expert and write a wrist-camera video")
    p.add_argument("--env", type=env_id, default=DEFAULT_ENV, help=f"task id (default {DEFAULT_ENV})")
    p.add_argument("--episodes", type=positive_int, default=2)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=positive_int, default=128, help="camera image size in pixels")
    p.add_argument("--out", default="outputs/rollout.mp4", help="video file (.mp4 or .gif)")
    p.add_argument("--overview", action="store_true", help="put the overview camera beside the wrist view")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE", help="env kwarg, e.g. num_toys=2")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("expert-eval", help="expert success over many seeds (resumable JSON lines)")
    p.add_argument("--env", type=env_id_or_all, default="all", help="task id or 'all'")
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default="outputs/expert_eval.jsonl")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_expert_eval)

    p = sub.add_parser("memory-demand", help="expert success at three knowledge levels, and how long the decisive "
                                             "objects stay out of view (resumable JSON lines)")
    p.add_argument("--env", type=env_id_or_all, default="all", help="task id or 'all' (CleanTable per toy count)")
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--knowledge", choices=("all", "privileged", "observed", "memoryless"), default="all")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="one scenario's env kwargs (default: each task's scenarios)")
    p.add_argument("--out", default="leaderboard/memory_demand.jsonl")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_memory_demand)
    p = sub.add_parser("collect", help="collect expert demos into an episode store (resumable)")
    p.add_argument("--env", type=env_id, default=DEFAULT_ENV)
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="successful demos wanted (default: 300 tabletop, 400 Spot)")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=non_negative_int, default=0, help="first seed; episode k uses seed + k")
    p.add_argument("--workers", type=positive_int, default=None, help="processes (default: one per core)")
    p.add_argument("--size", type=positive_int, default=128, help="camera image size")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--overwrite", action="store_true", help="replace an existing store at --out")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="tabletop: execute the expert's actions with correlated noise of this std (normalised "
                        "units) and record its corrections (DART-style demos); 0: clean")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("inspect", help="summarise and check a stored dataset (exit 1 if damaged)")
    p.add_argument("dataset")
    p.add_argument("--verify", action="store_true",
                   help="decode every chunk and check it against its checksum (default: structure only)")
    p.add_argument("--quarantine", action="store_true",
                   help="move damaged episodes to DATASET/quarantine, so `collect` collects their seeds again")
    p.add_argument("--strip", default=None, help="write a PNG strip of frames here")
    p.add_argument("--episodes", type=positive_int, default=3, help="episodes in the strip")
    p.add_argument("--frames", type=positive_int, default=6, help="frames per episode in the strip")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export-lerobot", help="export the successful demos as a LeRobotDataset")
    p.add_argument("dataset")
    p.add_argument("out")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--codebase-version", default="v3.0", choices=("v3.0", "v2.1"),
                   help="v3.0: lerobot >= 0.4 (default); v2.1: older lerobot")
    p.add_argument("--pix-fmt", default="yuv420p", choices=("yuv420p", "yuv444p"),
                   help="yuv420p: what lerobot records and browsers play; yuv444p: full-resolution colour")
    p.add_argument("--crf", type=int, default=18, help="x264 quality, 0 (best) .. 51 (lerobot records at 30)")
    p.add_argument("--task", default=None, help="the task string (default: the env's instruction)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export_lerobot)

    p = sub.add_parser("view", help="see what the scene graph holds during an expert rollout")
    p.add_argument("env", nargs="?", type=env_id, default=DEFAULT_ENV,
                   help="an sg_bench task, or any MuJoCo env id with --instruction (e.g. Reacher-v5)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=positive_int, default=128)
    p.add_argument("--out", default="outputs/scene_graph.mp4", help=".mp4/.gif video, or .png for a strip")
    p.add_argument("--strip", type=positive_int, default=6, help="frames in a PNG strip")
    p.add_argument("--instruction", default=None, help="task description (required for a third-party env)")
    p.add_argument("--camera", default=None, help="camera to read (third-party: a model camera or 'free', "
                   "'free:azimuth,elevation,distance'; default free)")
    p.add_argument("--max-steps", type=positive_int, default=None, help="stop earlier than the env's own limit")
    p.add_argument("--no-memory", action="store_true", help="the Visible-Objects baseline")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("train", help="train an agent (a method preset at a tier) from an episode store (resumable)")
    p.add_argument("--method", required=True, help="rgb, visible_objects, scene_graph, sg_no_3d, sg_no_location, "
                   "ptp or oracle_state")
    p.add_argument("--data", required=True, help="the episode store (from `sg-bench collect`)")
    p.add_argument("--tier", default="quick", choices=TIER_NAMES)
    p.add_argument("--out", required=True, help="run directory; a rerun continues from OUT/last.pt")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--steps", type=positive_int, default=None, help="total training steps (default: the tier's)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (1: two jobs share two cores)")
    p.add_argument("--eval-workers", type=positive_int, default=None, metavar="N",
                   help="run the in-training evaluations on N processes (default: --threads); they give the "
                        "in-process records, so --threads 1 --eval-workers 2 keeps one-thread weights on two cores")
    p.add_argument("--no-evaluations", action="store_true",
                   help="skip the in-training evaluations (the same weights): for a run trained again for its "
                        "weights only")
    p.add_argument("--max-episodes", type=positive_int, default=None, help="use only the first N demos")
    p.add_argument("--frozen-from", default=None, help="ptp: the short-context (rgb) checkpoint whose encoder it freezes")
    p.add_argument("--dinov2", default=None, metavar="CHECKPOINT",
                   help="graph methods: frozen DINOv2 node features from this local transformers checkpoint folder "
                        "(the paper tier's appearance), computed once per dataset and cached")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config field of the preset, e.g. --set diffusion.prediction_type=sample "
                        "(recorded in the checkpoint's config)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    add_demo(sub, run_demo)
    add_evaluate(sub, run_evaluate)
    add_sweep(sub, run_sweep)
    add_leaderboard(sub, run_leaderboard)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    provenance()  # read once, now: rows written later record the code this process loaded
    if args.command is None:  # the main job on its embedded default
        args = parser.parse_args(["demo", *([] if argv is None else argv)])
    try:
        return args.func(args)
    except SgBenchError as exc:  # raised on purpose: the message says what to fix; anything else is a bug
        print(f"sg-bench: error: {exc}", file=sys.stderr)
        return 3 if isinstance(exc, RuntimeError) else 2  # 3: StoreError (a store that cannot be used as asked)


if __name__ == "__main__":
    raise SystemExit(main())
