"""Round trip through lerobot itself: export a store, load it with ``LeRobotDataset(repo_id, root=...)`` in a
Python that has lerobot (its own venv: lerobot pins its own torch), and compare what lerobot hands out with the
store, frame by frame.

    python benchmarks/lerobot_roundtrip.py --lerobot-python /work/venv-lerobot/bin/python [--store DIR]

Without --store it collects 2 PineappleBowl demos at 64x64 into a temporary folder. Compared: the number of
episodes and frames; each episode's rows (``dataset_from_index``/``dataset_to_index``) and, per frame,
``episode_index``, ``frame_index``, ``timestamp`` = frame_index / fps; ``observation.state`` and ``action``
bit for bit with the store's proprio and action; reward, success, per-subtask success, the task string,
``subtask_index`` (the subtask being worked on) and the subtask string; lerobot's own episode-edge padding
(``delta_timestamps``: the action after an episode's last frame and the state before its first are padding); and
every camera's decoded frames against the stored RGB: mean absolute error per frame (in 0..255 levels) under
--tolerance, and no frame matched better by another stored frame of its episode (a frame or episode offset would
be). Prints one JSON line (also to --json); exit 1 when a check fails.

The half that runs under ``--lerobot-python`` (``--load``) imports only lerobot, numpy and pandas (a lerobot
dependency), never sg_bench. It targets lerobot 0.7.1 and keeps reading the older API: where lerobot hands out the
subtask string itself (``item["subtask"]``, from ``meta.subtasks``), that string is compared; lerobot 0.7 no longer
loads ``meta/subtasks.parquet`` and hands out only the ``subtask_index`` column, so there the string compared is the
row ``subtask_index`` of ``meta/subtasks.parquet``, looked up as lerobot looks up ``task`` (``tasks.iloc[i].name``);
the JSON's ``subtask_source`` says which. The decoder is read from ``video_backend`` or (lerobot 0.7)
``_video_backend``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO_ID = "local/sg_bench_roundtrip"
ALIGN_MARGIN = 0.5
"""A stored frame other than its own may match a decoded frame better by at most this many levels (mean abs)."""
ALIGN_WINDOW = 8
"""The other stored frames looked at: up to this many before and after, in the same episode."""
SHIFTS = 3
"""Whole-episode offsets tried (frames): the stored frames must fit the decoded ones best unshifted."""


def _video_backend(ds) -> str | None:
    """The decoder a LeRobotDataset uses: ``video_backend`` in older lerobot, ``_video_backend`` in 0.7."""
    for name in ("video_backend", "_video_backend"):
        backend = getattr(ds, name, None)
        if isinstance(backend, str):
            return backend
    reader = getattr(ds, "reader", None)
    return getattr(reader, "_video_backend", None)


def _subtask_names(ds, root: str, subtask_index: np.ndarray) -> np.ndarray:
    """Each frame's subtask string, row `subtask_index` of ``meta/subtasks.parquet`` (``meta.subtasks`` where lerobot
    still loads it), for a lerobot that does not hand the string out."""
    table = getattr(ds.meta, "subtasks", None)
    if table is None:
        import pandas as pd

        table = pd.read_parquet(Path(root) / "meta" / "subtasks.parquet")
    return np.array([str(table.iloc[int(i)].name) for i in subtask_index.reshape(-1)])


def load_with_lerobot(root: str, dump: str, backend: str | None) -> None:
    """Run under the lerobot Python: everything LeRobotDataset hands out, into `dump` (.npz + .json)."""
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    t0 = time.perf_counter()
    ds = LeRobotDataset(REPO_ID, root=root, video_backend=backend)
    load_s = time.perf_counter() - t0
    videos = ds.meta.video_keys
    t0 = time.perf_counter()
    items = [ds[i] for i in range(len(ds))]
    read_s = time.perf_counter() - t0
    arrays = {}
    for key in items[0]:
        if key in videos:  # (C, H, W) float in [0, 1] -> (H, W, C) uint8, what the store holds
            arrays[key] = np.stack([(it[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for it in items])
        elif isinstance(items[0][key], str):
            arrays[key] = np.array([it[key] for it in items])
        else:
            arrays[key] = np.stack([it[key].numpy() for it in items])
    if "subtask" in arrays:
        subtask_source = "lerobot"
    elif "subtask_index" in arrays:
        arrays["subtask"] = _subtask_names(ds, root, arrays["subtask_index"])
        subtask_source = "meta/subtasks.parquet[subtask_index]"
    else:
        subtask_source = None
    eps = ds.meta.episodes
    first = [int(i) for i in eps["dataset_from_index"]]
    last = [int(i) - 1 for i in eps["dataset_to_index"]]
    step = 1 / ds.fps
    edges = LeRobotDataset(REPO_ID, root=root, video_backend=backend,
                           delta_timestamps={"action": [0, step], "observation.state": [-step, 0]})
    arrays["pad_after_last"] = np.stack([edges[i]["action_is_pad"].numpy() for i in last])
    arrays["pad_before_first"] = np.stack([edges[i]["observation.state_is_pad"].numpy() for i in first])
    np.savez(dump + ".npz", **arrays)
    Path(dump + ".json").write_text(json.dumps({
        "lerobot": lerobot.__version__, "codebase_version": ds.meta.info.get("codebase_version"),
        "video_backend": _video_backend(ds), "subtask_source": subtask_source, "len": len(ds),
        "num_episodes": ds.num_episodes, "fps": ds.fps,
        "from_index": first, "to_index": [i + 1 for i in last], "video_keys": videos,
        "stats_keys": sorted(ds.meta.stats), "load_s": load_s, "read_s": read_s}))


def compare(store_path: Path, loaded: dict, meta: dict, tolerance: float) -> dict:
    """The checks (name -> passed) and the figures behind them."""
    import gymnasium as gym

    from sg_bench.data.store import EpisodeStore

    store = EpisodeStore(store_path)
    names = store.episodes()
    env = gym.make(store.meta["env_id"], obs_mode="state", **store.meta.get("env_kwargs", {}))
    instruction, cameras, subtasks = env.unwrapped.instruction, env.unwrapped.camera_names, env.unwrapped.subtask_names
    fps = int(env.unwrapped.control_hz)
    env.close()
    read = {k: [store.read_array(n, k) for n in names] for k in ("proprio", "action", "reward", "subtask_success")}
    lengths = [len(a) for a in read["action"]]
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    frame_index = np.concatenate([np.arange(t) for t in lengths])
    done = np.concatenate(read["subtask_success"]).astype(bool)
    prev = np.concatenate([np.concatenate([[0], np.cumprod(s, axis=1).sum(1)[:-1]]) for s in read["subtask_success"]])
    checks = {
        "frames": meta["len"] == bounds[-1], "episodes": meta["num_episodes"] == len(names), "fps": meta["fps"] == fps,
        "episode_bounds": meta["from_index"] == bounds[:-1].tolist() and meta["to_index"] == bounds[1:].tolist(),
        "episode_index": np.array_equal(loaded["episode_index"], np.repeat(np.arange(len(names)), lengths)),
        "frame_index": np.array_equal(loaded["frame_index"], frame_index),
        "index": np.array_equal(loaded["index"], np.arange(bounds[-1])),
        "timestamp": bool(np.allclose(loaded["timestamp"], frame_index / fps, atol=1e-6)),
        "state_exact": np.array_equal(loaded["observation.state"], np.concatenate(read["proprio"]).astype(np.float32)),
        "action_exact": np.array_equal(loaded["action"], np.concatenate(read["action"]).astype(np.float32)),
        "reward_exact": np.array_equal(loaded["next.reward"], np.concatenate(read["reward"]).astype(np.float32)),
        "success": np.array_equal(loaded["next.success"], done.all(1)),
        "subtask_success": np.array_equal(loaded["next.subtask_success"], done),
        "task": bool((loaded["task"] == instruction).all()),
        "subtask_index": "subtask_index" in loaded and np.array_equal(
            loaded["subtask_index"].reshape(-1), np.minimum(prev, len(subtasks) - 1)),
        "subtask": "subtask" in loaded and loaded["subtask"].tolist() == [
            subtasks[min(int(p), len(subtasks) - 1)] for p in prev],
        "pad_after_last": loaded["pad_after_last"].tolist() == [[False, True]] * len(names),
        "pad_before_first": loaded["pad_before_first"].tolist() == [[True, False]] * len(names),
        "stats_cover_features": set(meta["stats_keys"]) >= {"action", "observation.state",
                                                            *(f"observation.images.{c}" for c in cameras)},
    }
    figures = {}
    for cam in cameras:
        key = f"observation.images.{cam}"
        stored = [store.read_array(n, f"{cam}_rgb").astype(np.int16) for n in names]
        decoded = loaded[key].astype(np.int16)
        errs, misaligned, shifts = [], 0, []
        for e, frames in enumerate(stored):
            dec = decoded[bounds[e]:bounds[e + 1]]
            for t in range(len(dec)):
                lo = max(0, t - ALIGN_WINDOW)
                near = np.abs(dec[t][None] - frames[lo:t + ALIGN_WINDOW + 1]).mean(axis=(1, 2, 3))
                best = int(near.argmin())
                errs.append(near[t - lo])
                # closer to another stored frame that differs from its own by more than twice the codec error
                distinct = np.abs(frames[t] - frames[lo + best]).mean() > 2 * near[best]
                misaligned += int(near[t - lo] - near[best] > ALIGN_MARGIN and distinct)
            # the whole episode decoded k frames late or early would fit better at shift k
            fit = {k: np.abs(dec[max(0, k):len(dec) + min(0, k)] - frames[max(0, -k):len(dec) - max(0, k)]).mean()
                   for k in range(-SHIFTS, SHIFTS + 1)}
            shifts.append(min(fit, key=fit.get))
        errs = np.array(errs)
        per_episode = zip(np.split(decoded, bounds[1:-1]), stored, strict=True)
        mse = float(np.mean([((d - s) ** 2).mean() for d, s in per_episode]))
        figures[cam] = {"mean_abs_error": round(float(errs.mean()), 3), "max_frame_mean_abs_error":
                        round(float(errs.max()), 3), "psnr_db": round(10 * np.log10(255**2 / mse), 2),
                        "misaligned_frames": misaligned, "best_shift_per_episode": shifts}
        checks[f"{cam}_within_tolerance"] = bool(errs.max() <= tolerance)
        checks[f"{cam}_aligned"] = misaligned == 0 and not any(shifts)
    return {"checks": {k: bool(v) for k, v in checks.items()}, "video": figures}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lerobot-python", default=sys.executable, help="a Python with lerobot installed")
    p.add_argument("--store", type=Path, help="an sg_bench episode store (default: collect 2 PineappleBowl demos)")
    p.add_argument("--out", type=Path, help="where the export goes (default: a temporary folder)")
    p.add_argument("--pix-fmt", default="yuv420p", choices=("yuv420p", "yuv444p"))
    p.add_argument("--crf", type=int, default=18)
    p.add_argument("--data-file-mb", type=float, default=None, help="roll data files over at this size")
    p.add_argument("--video-file-mb", type=float, default=None, help="roll video files over at this size")
    p.add_argument("--video-backend", default=None, help="lerobot's decoder (default: lerobot's own choice)")
    p.add_argument("--tolerance", type=float, default=8.0,
                   help="largest mean abs error of one decoded frame, in 0..255 levels")
    p.add_argument("--json", type=Path, help="also write the result here")
    p.add_argument("--load", help=argparse.SUPPRESS)
    p.add_argument("--dump", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.load:
        load_with_lerobot(args.load, args.dump, args.video_backend)
        return 0

    from sg_bench.data import lerobot as export

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        store = args.store
        if store is None:
            from sg_bench.data.collect import collect

            store = tmp / "store"
            collect("sg_bench/PineappleBowl-v0", 2, store, image_size=64, progress=False, git_commit="roundtrip")
        out = args.out or tmp / "export"
        sizes = {k: v for k, v in (("data_file_mb", args.data_file_mb), ("video_file_mb", args.video_file_mb)) if v}
        t0 = time.perf_counter()
        export.export_lerobot(store, out, overwrite=True, video=export.VideoOptions(args.pix_fmt, args.crf), **sizes)
        export_s = time.perf_counter() - t0
        dump = str(tmp / "loaded")
        cmd = [args.lerobot_python, __file__, "--load", str(out), "--dump", dump]
        if args.video_backend:
            cmd += ["--video-backend", args.video_backend]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            print(run.stdout + run.stderr, file=sys.stderr)
            print(f"lerobot could not load the export ({' '.join(cmd)} exited {run.returncode})", file=sys.stderr)
            return 1
        meta = json.loads(Path(dump + ".json").read_text())
        with np.load(dump + ".npz") as npz:
            loaded = dict(npz)
        result = compare(store, loaded, meta, args.tolerance)
    result = {"ok": all(result["checks"].values()), **result, "lerobot": meta["lerobot"],
              "codebase_version": meta["codebase_version"], "video_backend": meta["video_backend"],
              "subtask_source": meta.get("subtask_source"),
              "frames": meta["len"], "episodes": meta["num_episodes"], "pix_fmt": args.pix_fmt, "crf": args.crf,
              "tolerance": args.tolerance, "export_s": round(export_s, 2), "lerobot_load_s": round(meta["load_s"], 2),
              "lerobot_items_per_s": round(meta["len"] / meta["read_s"], 1)}
    line = json.dumps(result)
    print(line)
    if args.json:
        args.json.write_text(line + "\n")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
