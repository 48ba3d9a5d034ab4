"""Export an episode store to the LeRobotDataset format (v2.1 layout), so the demos work outside sg_bench.

Written without importing ``lerobot`` (whose install needs torchvision); needs ``pyarrow`` (extra ``lerobot``)
and ffmpeg through ``imageio-ffmpeg``::

    OUT/meta/info.json, tasks.jsonl, episodes.jsonl, episodes_stats.jsonl
    OUT/data/chunk-000/episode_000000.parquet      observation.state, action, timestamp, frame_index, ...
    OUT/videos/chunk-000/observation.images.<cam>/episode_000000.mp4

Every camera's RGB becomes a video feature; proprio is ``observation.state``; depth and segmentation stay in the
sg_bench store (LeRobot has no standard feature for them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sg_bench.data.store import EpisodeStore, StoreError

CODEBASE_VERSION = "v2.1"
CHUNK = 1000


def _stats(x: np.ndarray) -> dict:
    x = x.reshape(len(x), -1).astype(np.float64)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [len(x)]}


def export_lerobot(store_path: str | Path, out: str | Path, *, task: str | None = None, overwrite: bool = False) -> Path:
    """Write the successful episodes of `store_path` as a LeRobotDataset at `out`; returns `out`."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise ImportError("the LeRobot export needs pyarrow: pip install 'sg-bench[lerobot]'") from exc
    import imageio.v2 as imageio

    store = EpisodeStore(store_path)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise StoreError(f"{out} exists and is not empty; pass overwrite=True to replace it")
    names = store.episodes()
    if not names:
        raise StoreError(f"{store_path} holds no successful episodes to export")
    import gymnasium as gym

    import sg_bench  # noqa: F401

    env_id = store.meta["env_id"]
    spec = gym.spec(env_id)
    env = gym.make(env_id, obs_mode="state", **store.meta.get("env_kwargs", {}))
    task = task or env.unwrapped.instruction
    cameras = list(env.unwrapped.camera_names)
    fps = float(env.unwrapped.control_hz)
    env.close()
    first = store.open_episode(names[0])
    features = {
        "observation.state": {"dtype": "float32", "shape": [int(first["proprio"].shape[1])], "names": None},
        "action": {"dtype": "float32", "shape": [int(first["action"].shape[1])], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
    }
    for cam in cameras:
        h, w = first[f"{cam}_rgb"].shape[1:3]
        features[f"observation.images.{cam}"] = {
            "dtype": "video", "shape": [int(h), int(w), 3], "names": ["height", "width", "channels"],
            "info": {"video.fps": fps, "video.height": int(h), "video.width": int(w), "video.channels": 3,
                     "video.codec": "h264", "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                     "has_audio": False}}
    (out / "meta").mkdir(parents=True, exist_ok=True)
    index = 0
    episodes, ep_stats = [], []
    for e, name in enumerate(names):
        state = store.read_array(name, "proprio").astype(np.float32)
        action = store.read_array(name, "action").astype(np.float32)
        t = len(action)
        chunk = e // CHUNK
        table = pa.table({
            "observation.state": pa.array(list(state), type=pa.list_(pa.float32())),
            "action": pa.array(list(action), type=pa.list_(pa.float32())),
            "timestamp": pa.array(np.arange(t, dtype=np.float32) / fps),
            "frame_index": pa.array(np.arange(t, dtype=np.int64)),
            "episode_index": pa.array(np.full(t, e, dtype=np.int64)),
            "index": pa.array(np.arange(index, index + t, dtype=np.int64)),
            "task_index": pa.array(np.zeros(t, dtype=np.int64)),
            "next.done": pa.array(np.arange(t) == t - 1),
        })
        path = out / "data" / f"chunk-{chunk:03d}" / f"episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        stats = {"observation.state": _stats(state), "action": _stats(action)}
        for cam in cameras:
            frames = store.read_array(name, f"{cam}_rgb")
            vpath = out / "videos" / f"chunk-{chunk:03d}" / f"observation.images.{cam}" / f"episode_{e:06d}.mp4"
            vpath.parent.mkdir(parents=True, exist_ok=True)
            imageio.mimwrite(vpath, list(frames), fps=fps, codec="libx264", macro_block_size=1,
                             ffmpeg_params=["-pix_fmt", "yuv420p"])
            img = frames.astype(np.float64) / 255.0
            stats[f"observation.images.{cam}"] = {
                k: np.asarray(getattr(img, k)(axis=(0, 1, 2))).reshape(3, 1, 1).tolist() for k in ("min", "max", "mean", "std")}
            stats[f"observation.images.{cam}"]["count"] = [t]
        episodes.append({"episode_index": e, "tasks": [task], "length": t})
        ep_stats.append({"episode_index": e, "stats": stats})
        index += t
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": "franka_panda" if "wrist" in cameras else "spot",
        "total_episodes": len(names), "total_frames": index, "total_tasks": 1,
        "total_videos": len(names) * len(cameras), "total_chunks": (len(names) - 1) // CHUNK + 1,
        "chunks_size": CHUNK, "fps": fps, "splits": {"train": f"0:{len(names)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": features,
        "sg_bench": {"source": str(store_path), "env_id": env_id, "max_episode_steps": spec.max_episode_steps,
                     **{k: store.meta.get(k) for k in ("env_kwargs", "image_size", "git_commit", "package_version")}},
    }
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (out / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": task}) + "\n")
    (out / "meta" / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in episodes))
    (out / "meta" / "episodes_stats.jsonl").write_text("".join(json.dumps(r) + "\n" for r in ep_stats))
    return out
