"""Export an episode store as a LeRobotDataset in the layout lerobot reads today (codebase v3.0, lerobot >= 0.4).

Written without importing ``lerobot`` (its install pins its own torch); needs ``pyarrow`` and ``pandas`` (extra
``lerobot``) and the ffmpeg that ``imageio-ffmpeg`` ships. Layout, as lerobot's ``LeRobotDataset`` documents it::

    OUT/meta/info.json                          fps, features, path templates, totals, file sizes, sg_bench provenance
    OUT/meta/stats.json                         per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    OUT/meta/tasks.parquet                      the instruction (index) -> task_index
    OUT/meta/subtasks.parquet                   the task's subtask names (index) -> subtask_index
    OUT/meta/episodes/chunk-000/file-000.parquet  a row per episode: length, tasks, its rows in the data files
                                                (data/chunk_index, data/file_index, dataset_from/to_index), per
                                                camera its video file and from/to_timestamp, its stats/<feature>/<stat>
    OUT/data/chunk-000/file-000.parquet         a row per frame, many episodes per file
    OUT/videos/observation.images.<cam>/chunk-000/file-000.mp4
                                                many episodes back to back; episode e starts at its from_timestamp

Per frame: ``observation.images.<cam>`` (a video for every camera of the task), ``observation.state`` (proprio),
``action``, ``next.reward``, ``next.done``, ``next.success`` (every subtask done after the step),
``next.subtask_success`` (each subtask, latched, after the step; ``names`` = the subtask names),
``next.subtasks_completed`` (the leading run of done subtasks: the task's progress), ``subtask_index`` (the
subtask being worked on at this frame; lerobot hands its name out as ``item["subtask"]``), and lerobot's
``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``. Depth and segmentation stay in the
sg_bench store (LeRobot has no standard feature for them). fps is the env's control rate.

Files roll over at lerobot's sizes (100 MB of data, 200 MB of video per file, 1000 files per chunk folder) by
lerobot's rule: an episode goes to a new file when it would take the current one past its size (an episode
never spans files; each is encoded on its own, then a file's episodes are joined without re-encoding).
Statistics are exact: pixel statistics come from per-channel histograms of the stored uint8 frames (lerobot
samples frames), low-dim quantiles from ``np.quantile``. ``codebase_version="v2.1"`` writes the older layout
(a parquet and an mp4 per episode, ``meta/*.jsonl``) for lerobot < 0.4.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import imageio_ffmpeg
import numpy as np
from tqdm import tqdm

from sg_bench.data.store import EpisodeStore, StoreError
from sg_bench.envs.spot.base import SpotEnv
from sg_bench.errors import ConfigError

try:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
except ImportError:  # the `lerobot` extra; export_lerobot says how to install it
    pd = pa = pq = None

CODEBASE_VERSIONS = ("v3.0", "v2.1")
CHUNKS_SIZE = 1000
"""Files per chunk folder (lerobot's DEFAULT_CHUNK_SIZE)."""
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
PATHS = {  # (data_path, video_path) as info.json states them
    "v3.0": ("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
             "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"),
    "v2.1": ("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
             "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"),
}
ENCODE_DIR = ".encode"
"""Episode videos waiting to be joined, inside the export's temporary folder."""


@dataclass(frozen=True)
class VideoOptions:
    """How camera frames are encoded: H.264 (lerobot's ``h264``) through imageio-ffmpeg's ffmpeg."""

    pix_fmt: str = "yuv420p"
    """``yuv420p`` is what lerobot records and browsers play (colour at half resolution: at 64x64 px about 3/255
    mean error, more at colour edges); ``yuv444p`` keeps full-resolution colour (about half the error)."""
    crf: int = 18
    """x264 constant rate factor, 0 (best) .. 51; lerobot records at 30."""
    gop: int = 2
    """Frames between keyframes; lerobot's 2 keeps decoding one frame per training sample cheap."""

    def __post_init__(self):
        if self.pix_fmt not in ("yuv420p", "yuv444p"):
            raise ConfigError(f"pix_fmt={self.pix_fmt!r}: use 'yuv420p' (what lerobot records) or 'yuv444p'")
        if not 0 <= self.crf <= 51:
            raise ConfigError(f"crf={self.crf}: x264 takes 0 (best) .. 51 (worst)")
        if self.gop < 1:
            raise ConfigError(f"gop={self.gop}: frames between keyframes must be >= 1 (lerobot uses 2)")


@dataclass(frozen=True)
class _Task:
    """What the env says about a store's episodes."""

    env_id: str
    instruction: str
    cameras: tuple[str, ...]
    fps: int
    subtasks: tuple[str, ...]
    robot_type: str
    max_episode_steps: int | None


def _describe(store: EpisodeStore, task: str | None) -> _Task:
    env_id = store.meta["env_id"]
    env = gym.make(env_id, obs_mode="state", **store.meta.get("env_kwargs", {}))
    try:
        u = env.unwrapped
        fps = float(u.control_hz)
        if fps != round(fps):
            raise ConfigError(f"{env_id} runs at {fps} Hz; LeRobotDataset stores an integer fps")
        if not u.subtask_names:
            raise ConfigError(f"{env_id} declares no subtasks; the export writes subtask progress per frame")
        return _Task(env_id, task or u.instruction, tuple(u.camera_names), int(fps), tuple(u.subtask_names),
                     "spot" if isinstance(u, SpotEnv) else "franka_panda", gym.spec(env_id).max_episode_steps)
    finally:
        env.close()


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    """lerobot's update_chunk_file_indices: CHUNKS_SIZE files per chunk folder."""
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


def _format(template: str, chunk: int, file: int, **kw) -> str:
    return template.format(chunk_index=chunk, file_index=file, episode_chunk=chunk,
                           episode_index=chunk * CHUNKS_SIZE + file, **kw)


class _Mp4Files:
    """One camera's episodes into mp4 files of up to `max_mb` (or, in v2.1, one per episode), as lerobot's own
    v2.1 -> v3.0 conversion groups them: each episode is encoded on its own (so its size is known), then the
    episodes of a file are joined without re-encoding. Frame k of a file is at time k / fps."""

    def __init__(self, root: Path, template: str, key: str, fps: int, opts: VideoOptions, max_mb: float,
                 per_episode: bool):
        self.root, self.template, self.key, self.fps, self.opts = root, template, key, fps, opts
        self.max_bytes, self.per_episode = max_mb * 2**20, per_episode
        self.scratch = root / ENCODE_DIR / key
        self.chunk = self.file = self.count = 0
        self.pending: list[Path] = []
        self.pending_bytes = self.pending_frames = 0

    def add(self, frames: np.ndarray) -> dict:
        path = self.scratch / f"{self.count:06d}.mp4"
        path.parent.mkdir(parents=True, exist_ok=True)
        self.count += 1
        h, w = frames.shape[1:3]
        writer = imageio_ffmpeg.write_frames(
            str(path), (w, h), fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out=self.opts.pix_fmt,
            quality=None, macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-crf", str(self.opts.crf), "-g", str(self.opts.gop), "-bf", "0"])
        writer.send(None)
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
        writer.close()
        size = path.stat().st_size
        if self.pending and (self.per_episode or self.pending_bytes + size >= self.max_bytes):
            self._flush()
            self.chunk, self.file = _next_file(self.chunk, self.file)
        start = self.pending_frames
        self.pending.append(path)
        self.pending_bytes += size
        self.pending_frames += len(frames)
        return {f"videos/{self.key}/chunk_index": self.chunk, f"videos/{self.key}/file_index": self.file,
                f"videos/{self.key}/from_timestamp": start / self.fps,
                f"videos/{self.key}/to_timestamp": self.pending_frames / self.fps}

    def close(self) -> None:
        if self.pending:
            self._flush()

    def _flush(self) -> None:
        out = self.root / _format(self.template, self.chunk, self.file, video_key=self.key)
        out.parent.mkdir(parents=True, exist_ok=True)
        if len(self.pending) == 1:
            os.replace(self.pending[0], out)
        else:
            listing = self.scratch / "concat.txt"
            # ffmpeg reads a listing's relative paths from the listing's folder: give it absolute ones
            listing.write_text("".join("file '{}'\n".format(str(p.resolve()).replace("'", "'\\''"))
                                       for p in self.pending))
            cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-f", "concat", "-safe", "0", "-i", str(listing),
                   "-c", "copy", str(out)]
            run = subprocess.run(cmd, capture_output=True, text=True)
            if run.returncode:
                raise RuntimeError(f"ffmpeg could not join {len(self.pending)} episode videos into {out}: "
                                   f"{run.stderr.strip()}")
            for p in self.pending:
                p.unlink()
        self.pending, self.pending_bytes, self.pending_frames = [], 0, 0


class _ParquetFiles:
    """Frame tables, episode after episode, into parquet files of up to `max_mb` (uncompressed; or, in v2.1, one
    per episode). An episode never spans two files."""

    def __init__(self, root: Path, template: str, max_mb: float, per_episode: bool):
        self.root, self.template, self.max_bytes, self.per_episode = root, template, max_mb * 2**20, per_episode
        self.chunk = self.file = self.bytes = 0
        self._writer = None

    def add(self, table) -> dict:
        if self._writer is not None and (self.per_episode or self.bytes + table.nbytes >= self.max_bytes):
            self.close()
            self.chunk, self.file = _next_file(self.chunk, self.file)
        if self._writer is None:
            path = self.root / _format(self.template, self.chunk, self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, table.schema, compression="snappy")
            self.bytes = 0
        self._writer.write_table(table)
        self.bytes += table.nbytes
        return {"data/chunk_index": self.chunk, "data/file_index": self.file}

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _features(task: _Task, state_dim: int, action_dim: int, sizes: dict[str, tuple[int, int]],
              opts: VideoOptions) -> dict:
    def vec(dtype: str, n: int, names=None) -> dict:
        return {"dtype": dtype, "shape": [n], "names": names, "fps": task.fps}

    features = {}
    for cam in task.cameras:
        h, w = sizes[cam]
        features[f"observation.images.{cam}"] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": "h264", "video.pix_fmt": opts.pix_fmt,
                     "video.is_depth_map": False, "video.fps": task.fps, "video.channels": 3, "has_audio": False}}
    features.update({
        "observation.state": vec("float32", state_dim), "action": vec("float32", action_dim),
        "next.reward": vec("float32", 1), "next.done": vec("bool", 1), "next.success": vec("bool", 1),
        "next.subtask_success": vec("bool", len(task.subtasks), list(task.subtasks)),
        "next.subtasks_completed": vec("int64", 1), "subtask_index": vec("int64", 1),
        "timestamp": vec("float32", 1), "frame_index": vec("int64", 1), "episode_index": vec("int64", 1),
        "index": vec("int64", 1), "task_index": vec("int64", 1),
    })
    return features


def _frames(store: EpisodeStore, name: str, episode: int, start: int, task: _Task) -> dict[str, np.ndarray]:
    """The per-frame columns of one episode (every feature but the videos)."""
    steps = store.episode_length(name)
    cols = {"observation.state": store.read_array(name, "proprio").astype(np.float32),
            "action": store.read_array(name, "action").astype(np.float32),
            "next.reward": store.read_array(name, "reward").astype(np.float32),
            "next.subtask_success": store.read_array(name, "subtask_success").astype(bool)}
    for key, value in cols.items():
        if len(value) != steps:
            raise StoreError(f"{store.path}/{name}: {key} has {len(value)} steps, the episode {steps}; the store "
                             "is damaged: run `sg-bench inspect --verify --quarantine` and collect again")
    done = cols["next.subtask_success"]
    completed = np.cumprod(done, axis=1).sum(axis=1)
    t = np.arange(steps)
    cols.update({
        "next.done": t == steps - 1, "next.success": done.all(axis=1),
        "next.subtasks_completed": completed.astype(np.int64),
        "subtask_index": np.minimum(np.concatenate([[0], completed[:-1]]), len(task.subtasks) - 1).astype(np.int64),
        "timestamp": (t / task.fps).astype(np.float32), "frame_index": t.astype(np.int64),
        "episode_index": np.full(steps, episode, dtype=np.int64), "index": (start + t).astype(np.int64),
        "task_index": np.zeros(steps, dtype=np.int64),
    })
    return cols


def _arrow_table(cols: dict[str, np.ndarray], features: dict):
    """Columns typed as lerobot's ``get_hf_features_from_features`` reads them: shape [1] a scalar, shape [n] a
    fixed-size list."""
    arrays = {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        flat = pa.array(cols[key].reshape(-1), type=getattr(pa, {"bool": "bool_"}.get(ft["dtype"], ft["dtype"]))())
        arrays[key] = flat if ft["shape"] == [1] else pa.FixedSizeListArray.from_arrays(flat, ft["shape"][0])
    return pa.table(arrays)


def _vector_stats(x: np.ndarray) -> dict:
    x = x.reshape(len(x), -1).astype(np.float64)
    stats = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([len(x)])}
    stats.update({k: np.quantile(x, q, axis=0) for k, q in QUANTILES.items()})
    return {k: v.tolist() for k, v in stats.items()}


def _pixel_histogram(frames: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each uint8 value per channel of (T, H, W, 3) frames."""
    return np.stack([np.bincount(frames[..., c].ravel(), minlength=256) for c in range(3)])


def _histogram_stats(hist: np.ndarray, n_frames: int) -> dict:
    """lerobot's image statistics (values in [0, 1], shape (3, 1, 1) per channel) from pixel histograms."""
    v = np.arange(256) / 255.0
    n = hist.sum(axis=1)
    mean = hist @ v / n
    cum = np.cumsum(hist, axis=1)
    stats = {"min": v[np.argmax(hist > 0, axis=1)], "max": v[255 - np.argmax(hist[:, ::-1] > 0, axis=1)],
             "mean": mean, "std": np.sqrt(np.maximum(hist @ v**2 / n - mean**2, 0))}
    stats.update({k: v[np.argmax(cum >= q * n[:, None], axis=1)] for k, q in QUANTILES.items()})
    stats = {k: x.reshape(3, 1, 1).tolist() for k, x in stats.items()}
    return {**stats, "count": [n_frames]}


def _write_tables(out: Path, version: str, task: _Task, episodes: list[dict], ep_stats: list[dict]) -> None:
    if version == "v2.1":
        rows = [{"task_index": 0, "task": task.instruction}]
        (out / "meta" / "tasks.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        (out / "meta" / "episodes.jsonl").write_text("".join(json.dumps(
            {k: ep[k] for k in ("episode_index", "tasks", "length")}) + "\n" for ep in episodes))
        (out / "meta" / "episodes_stats.jsonl").write_text("".join(json.dumps(
            {"episode_index": i, "stats": s}) + "\n" for i, s in enumerate(ep_stats)))
        return
    pd.DataFrame({"task_index": [0]}, index=[task.instruction]).to_parquet(out / "meta" / "tasks.parquet")
    pd.DataFrame({"subtask_index": range(len(task.subtasks))}, index=list(task.subtasks)).to_parquet(
        out / "meta" / "subtasks.parquet")
    rows = [{**ep, **{f"stats/{feat}/{k}": v for feat, s in stats.items() for k, v in s.items()},
             "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            for ep, stats in zip(episodes, ep_stats, strict=True)]
    path = out / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), path)


def export_lerobot(store_path: str | Path, out: str | Path, *, task: str | None = None, overwrite: bool = False,
                   codebase_version: str = "v3.0", video: VideoOptions = VideoOptions(),
                   data_file_mb: float = DATA_FILE_MB, video_file_mb: float = VIDEO_FILE_MB,
                   progress: bool = False) -> Path:
    """Write the successful episodes of `store_path` as a LeRobotDataset at `out` (written beside it under a
    temporary name, then renamed); returns `out`. `task` replaces the env's instruction."""
    if codebase_version not in CODEBASE_VERSIONS:
        raise ConfigError(f"codebase_version={codebase_version!r}: use one of {CODEBASE_VERSIONS} (v3.0: lerobot "
                          ">= 0.4; v2.1: older lerobot)")
    if pa is None or pd is None:
        raise ImportError("the LeRobot export needs pyarrow and pandas: pip install 'sg-bench[lerobot]'")
    store = EpisodeStore(store_path)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise StoreError(f"{out} exists and is not empty; pass overwrite=True (--overwrite) to replace it")
    names = store.episodes()
    if not names:
        raise StoreError(f"{store_path} holds no successful episodes to export; collect some with `sg-bench collect`")
    src = _describe(store, task)
    first = store.open_episode(names[0])
    if tuple(first.attrs["subtask_names"]) != src.subtasks:
        raise StoreError(f"{store_path} records subtasks {tuple(first.attrs['subtask_names'])}, {src.env_id} now has "
                         f"{src.subtasks}; collect the store again with this sg_bench")
    missing = [k for k in ("proprio", "action", "reward", "subtask_success", *(f"{c}_rgb" for c in src.cameras))
               if k not in first.array_keys()]
    if missing:
        raise StoreError(f"{store_path}/{names[0]} has no {missing} (arrays: {sorted(first.array_keys())}); the export "
                         f"needs every camera's rgb: collect with an obs mode that renders them")
    sizes = {cam: tuple(int(s) for s in first[f"{cam}_rgb"].shape[1:3]) for cam in src.cameras}
    if video.pix_fmt == "yuv420p" and any(h % 2 or w % 2 for h, w in sizes.values()):
        raise ConfigError(f"camera sizes {sizes}: yuv420p needs even sizes; pass pix_fmt='yuv444p' (--pix-fmt)")
    features = _features(src, first["proprio"].shape[1], first["action"].shape[1], sizes, video)

    tmp = out.parent / f".tmp-{out.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        (tmp / "meta").mkdir(parents=True)
        info, stats, episodes, ep_stats = _write_frames(store, names, tmp, src, features, codebase_version, video,
                                                        data_file_mb, video_file_mb, progress)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=2))
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
        _write_tables(tmp, codebase_version, src, episodes, ep_stats)
        if out.exists():
            shutil.rmtree(out)
        os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _write_frames(store: EpisodeStore, names: list[str], root: Path, src: _Task, features: dict, version: str,
                  video: VideoOptions, data_file_mb: float, video_file_mb: float, progress: bool):
    """Data and video files of every episode; returns (info, stats, episode rows, per-episode stats)."""
    per_episode = version == "v2.1"
    data_path, video_path = PATHS[version]
    data = _ParquetFiles(root, data_path, data_file_mb, per_episode)
    videos = {cam: _Mp4Files(root, video_path, f"observation.images.{cam}", src.fps, video, video_file_mb,
                             per_episode) for cam in src.cameras}
    episodes, ep_stats, columns = [], [], []
    hists = {cam: np.zeros((3, 256), dtype=np.int64) for cam in src.cameras}
    total = 0
    try:
        for e, name in enumerate(tqdm(names, desc=f"export {root.name}", unit="episode", disable=not progress)):
            cols = _frames(store, name, e, total, src)
            steps = len(cols["action"])
            ep = {"episode_index": e, "tasks": [src.instruction], "length": steps,
                  **data.add(_arrow_table(cols, features)),
                  "dataset_from_index": total, "dataset_to_index": total + steps}
            stats = {k: _vector_stats(v) for k, v in cols.items()}
            for cam in src.cameras:
                frames = store.read_array(name, f"{cam}_rgb")
                if len(frames) != steps:
                    raise StoreError(f"{store.path}/{name}: {cam}_rgb has {len(frames)} frames, the episode {steps} "
                                     "steps; the store is damaged: run `sg-bench inspect --verify --quarantine`")
                ep.update(videos[cam].add(frames))
                hist = _pixel_histogram(frames)
                hists[cam] += hist
                stats[f"observation.images.{cam}"] = _histogram_stats(hist, steps)
            episodes.append(ep)
            ep_stats.append(stats)
            columns.append(cols)
            total += steps
        for writer in videos.values():
            writer.close()
    finally:
        data.close()
        shutil.rmtree(root / ENCODE_DIR, ignore_errors=True)
    stats = {k: _vector_stats(np.concatenate([c[k] for c in columns])) for k in columns[0]}
    stats.update({f"observation.images.{cam}": _histogram_stats(hists[cam], total) for cam in src.cameras})
    info = {
        "codebase_version": version, "robot_type": src.robot_type, "total_episodes": len(names),
        "total_frames": total, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": data_file_mb, "video_files_size_in_mb": video_file_mb, "fps": src.fps,
        "splits": {"train": f"0:{len(names)}"}, "data_path": data_path, "video_path": video_path,
        "features": features,
        "sg_bench": {"source": str(store.path), "env_id": src.env_id, "max_episode_steps": src.max_episode_steps,
                     "episodes": names, "video": asdict(video),
                     **{k: store.meta.get(k) for k in ("env_kwargs", "image_size", "git_commit", "package_version")}},
    }
    if per_episode:
        del info["data_files_size_in_mb"], info["video_files_size_in_mb"]
        info.update(total_chunks=(len(names) - 1) // CHUNKS_SIZE + 1, total_videos=len(names) * len(src.cameras))
    return info, stats, episodes, ep_stats
