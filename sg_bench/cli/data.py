"""`sg-bench` verbs of the data layer: ``collect``, ``inspect``, ``export-lerobot``."""

from __future__ import annotations

import json

from sg_bench.argtypes import non_negative_int, parse_kwargs, positive_int
from sg_bench.cli.common import DEFAULT_ENV, env_id, output_file


def cmd_collect(args) -> int:
    import os

    from sg_bench.data.collect import collect, default_episodes

    episodes = default_episodes(args.env) if args.episodes is None else args.episodes
    workers = args.workers or os.cpu_count() or 1
    summary = collect(args.env, episodes, args.out, seed=args.seed, workers=workers,
                      env_kwargs=parse_kwargs(args.kwarg), image_size=args.size, obs_mode=args.obs_mode,
                      overwrite=args.overwrite,
                      progress=not args.quiet, action_noise=args.action_noise,
                      expert_options=parse_kwargs(args.expert_option))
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


def add_parsers(sub) -> None:
    p = sub.add_parser("collect", help="collect expert demos into an episode store (resumable)")
    p.add_argument("--env", type=env_id, default=DEFAULT_ENV)
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="successful demos wanted (default: 300 tabletop, 400 Spot)")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=non_negative_int, default=0, help="first seed; episode k uses seed + k")
    p.add_argument("--workers", type=positive_int, default=None, help="processes (default: one per core)")
    p.add_argument("--size", type=positive_int, default=128, help="camera image size")
    p.add_argument("--obs-mode", choices=("rgbd", "state"), default="rgbd",
                   help="state: no camera frames (for the privileged-state policy; collection skips rendering)")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--overwrite", action="store_true", help="replace an existing store at --out")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="execute the expert's motion (the tabletop twist, the Spot base while walking) with "
                        "correlated noise of this std (normalised units) and record its corrections (DART-style "
                        "demos); 0: clean")
    p.add_argument("--expert-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a script option of the task's expert (CleanTable: toy_order=nearest|listed); recorded in "
                        "the store's metadata")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_collect)


    p = sub.add_parser("inspect", help="summarise and check a stored dataset (exit 1 if damaged)")
    p.add_argument("dataset")
    p.add_argument("--verify", action="store_true",
                   help="decode every chunk and check it against its checksum (default: structure only)")
    p.add_argument("--quarantine", action="store_true",
                   help="move damaged episodes to DATASET/quarantine, so `collect` collects their seeds again")
    p.add_argument("--strip", type=output_file(".png"), default=None, help="write a PNG strip of frames here")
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



__all__ = ["add_parsers"]
