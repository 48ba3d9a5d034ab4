"""Scene graphs of stored episodes, built offline by the wrapper's own per-step code and cached in the store.

The graph of every step of an episode comes from its stored frames (``{cam}_rgb``, ``_depth``,
``_segmentation``, ``_intrinsics``, ``_extrinsics``) run through `SceneGraph.update`, the code
`SceneGraphObservation` runs online, so training sees exactly what the policy sees when it acts (tested:
the offline graph equals the wrapper's observation on the same seed and actions).

Layout, under the dataset folder::

    DATASET/graphs/<key>/config.json      the graph config, the dataset identity and the format (what <key> hashes)
    DATASET/graphs/<key>/ep_000017.npz    one episode: the memory graph of every step (T, ...), plus its meta
    DATASET/graphs/<key>/.tmp-ep_...npz   a file being written (never read; the next writer replaces it)

``<key>`` is a hash of `FORMAT`, the dataset's env id, kwargs and image size, and every config field that
decides the stored arrays (`SceneGraphConfig.memory_graph_fields`): another config is another folder, never a
silent reuse. The modes (``memory``, ``drop``) are not in the key: the cache holds the memory graph with its
visibility flags and `derive_mode`, the function the wrapper applies online, derives the mode at load.
A file is written under a temporary name, flushed to disk and renamed; a file that does not load, was built
from another version of the episode (its seed, steps and array checksums are recorded) or lacks a key is
built again, never served.

    graph_episode(store_path, episode_name, config) -> {key: (T, ...) array}   builds it on a miss
    build_graph_cache(store_path, config, workers=1) -> summary                every episode; resumable
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sg_bench.data.collect import make_env
from sg_bench.data.errors import StoreError
from sg_bench.data.store import EPISODES, TMP_PREFIX, EpisodeStore
from sg_bench.processes import run_on_workers
from sg_bench.wrappers.adapters import make_adapter
from sg_bench.wrappers.graph_core import SceneGraph, SceneGraphConfig, derive_mode
from sg_bench.wrappers.perception.frame import CameraFrame
from sg_bench.wrappers.scene_graph import scene_graph_for

__all__ = ["CACHE_DIR", "FORMAT", "GraphConfig", "SceneGraphConfig", "build_graph_cache", "cache_dir",
           "config_key", "graph_episode"]

CACHE_DIR = "graphs"
FORMAT = "sg_bench.graphs/1"
"""Bump when the per-step algorithm changes what it stores: old caches then live under another key."""
FRAME_KEYS = ("rgb", "depth", "segmentation", "intrinsics", "extrinsics")
GraphConfig = SceneGraphConfig
"""The config the cache is keyed by is the wrapper's (`SceneGraphObservation.config`, `from_config`)."""


def _identity(store: EpisodeStore, config: SceneGraphConfig) -> dict[str, Any]:
    dataset = {k: store.meta.get(k) for k in ("env_id", "env_kwargs", "image_size", "obs_mode")}
    return {"format": FORMAT, "dataset": dataset, "config": config.memory_graph_fields()}


def config_key(store: EpisodeStore, config: SceneGraphConfig) -> str:
    """The cache folder's name: a hash of the format, the dataset identity and the config's memory-graph fields."""
    blob = json.dumps(_identity(store, config), sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_dir(store_path: str | os.PathLike, config: SceneGraphConfig) -> Path:
    """Where the graphs of `config` for the store at `store_path` live."""
    store = EpisodeStore(store_path)
    return store.path / CACHE_DIR / config_key(store, config)


def _fingerprint(store: EpisodeStore, name: str, split: str) -> str:
    attrs = dict(store.open_episode(name, split).attrs)
    blob = json.dumps([attrs.get("seed"), attrs.get("steps"), attrs.get("checksums")], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------- the offline pass
@dataclass
class _Context:
    """What the per-step code needs besides the frames: built once per store and config from the dataset's env."""

    graph: SceneGraph
    camera: str
    max_depth: float
    instance_names: dict[int, str]


def _context(store: EpisodeStore, config: SceneGraphConfig) -> _Context:
    meta = store.meta
    if meta.get("obs_mode", "rgbd") != "rgbd":
        raise StoreError(f"{store.path} was collected with obs_mode={meta.get('obs_mode')!r}: it holds no camera "
                         "frames to build scene graphs from; collect with obs_mode='rgbd'")
    # The dataset's env, built but never reset: the adapter reads its cameras, vocabulary and far plane (and
    # refuses a camera or image size the dataset does not have), exactly as the wrapper does online.
    env = make_env(meta["env_id"], dict(meta.get("env_kwargs") or {}), int(meta["image_size"]), "rgbd")
    try:
        adapter = make_adapter(env, config.camera, config.instruction, config.image_size)
        graph = scene_graph_for(adapter, config, meta["env_id"])
    finally:
        env.close()
    return _Context(graph, adapter.camera, adapter.max_depth, dict(adapter.instance_names))


def _compute(store: EpisodeStore, ctx: _Context, name: str, split: str) -> dict[str, np.ndarray]:
    """The memory graph of every step of stored episode `name`, (T, ...) per key."""
    attrs = dict(store.open_episode(name, split).attrs)
    stored_names = {int(k): v for k, v in (attrs.get("object_names") or {}).items()}
    if stored_names and stored_names != ctx.instance_names:
        raise StoreError(f"{store.path / split / name} holds objects {stored_names}, the env now builds "
                         f"{ctx.instance_names}: the env changed since collection; collect the dataset again")
    frames = {k: store.read_array(name, f"{ctx.camera}_{k}", split) for k in FRAME_KEYS}
    graph = ctx.graph
    graph.reset(seed=int(attrs["seed"]) if "seed" in attrs else None)  # the seed the wrapper's noise drew from
    steps: dict[str, list[np.ndarray]] = {}
    for t in range(len(frames["rgb"])):
        frame = CameraFrame(frames["rgb"][t], frames["depth"][t], frames["intrinsics"][t], frames["extrinsics"][t],
                            ctx.max_depth, frames["segmentation"][t], ctx.instance_names)
        arrays, _ = graph.update(frame)
        for k, v in arrays.items():
            steps.setdefault(k, []).append(v)
    return {k: np.stack(v) for k, v in steps.items()}


# -------------------------------------------------------------------------------------------- cache files
def _load(path: Path, meta: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """The arrays of a complete cache file whose meta matches `meta`, else None (missing, damaged or stale)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            stored = json.loads(str(f["__meta__"]))
            keys = stored.pop("keys")
            if stored != meta:
                return None
            arrays = {k: f[k] for k in keys}  # reading a member checks its CRC-32
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, json.JSONDecodeError):
        return None
    if not arrays or any(len(v) != meta["steps"] for v in arrays.values()):
        return None
    return arrays


def _is_current(path: Path, meta: dict[str, Any]) -> bool:
    """Whether a cache file opens and its meta matches `meta` (its arrays' CRCs are checked when loaded)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            stored = json.loads(str(f["__meta__"]))
            stored.pop("keys")
            return stored == meta
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, json.JSONDecodeError):
        return False


def _write(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write a cache file atomically: a temporary file in the same folder, flushed, then one rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{TMP_PREFIX}{path.stem}-{os.getpid()}.npz")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, __meta__=np.array(json.dumps(meta)), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_config(folder: Path, identity: dict[str, Any]) -> None:
    path = folder / "config.json"
    text = json.dumps(identity, indent=1, sort_keys=True, default=list)
    if path.is_file() and path.read_text() == text:
        return
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"{TMP_PREFIX}config-{os.getpid()}.json"
    tmp.write_text(text)
    os.replace(tmp, path)


def _remove_stale_tmp(folder: Path) -> int:
    """Delete temporary files left by writers no longer running (their pid ends the name); returns how many."""
    removed = 0
    for path in folder.glob(f"{TMP_PREFIX}*") if folder.is_dir() else ():
        pid = path.stem.rsplit("-", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            path.unlink(missing_ok=True)
            removed += 1
        except (PermissionError, OverflowError):
            pass  # alive under another user, or not a pid: leave it
    return removed


class _Cache:
    """One store and config: its folder, and the context built on the first miss."""

    def __init__(self, store_path: str | os.PathLike, config: SceneGraphConfig, split: str = EPISODES):
        if not isinstance(config, SceneGraphConfig):
            raise TypeError(f"config must be a SceneGraphConfig (sg_bench.data.graph_cache.GraphConfig), not "
                            f"{type(config).__name__}; build one with GraphConfig(max_nodes=..., ...) or take "
                            "SceneGraphObservation(...).config")
        self.store, self.split = EpisodeStore(store_path), split
        self.config = replace(config, memory=True, drop=())  # what is stored: the memory graph
        self.identity = _identity(self.store, self.config)
        self.folder = self.store.path / CACHE_DIR / config_key(self.store, self.config)
        self._ctx: _Context | None = None

    @property
    def files(self) -> Path:
        """The folder of this split's episode files (failed demos get a subfolder)."""
        return self.folder if self.split == EPISODES else self.folder / self.split

    def path(self, name: str) -> Path:
        return self.files / f"{name}.npz"

    def meta(self, name: str) -> dict[str, Any]:
        """What a cache file of episode `name` must record to be served: format, key, episode, its steps and
        the fingerprint of the stored episode (seed, steps, array checksums)."""
        steps = self.store.episode_length(name, self.split)
        return {"format": FORMAT, "key": self.folder.name, "episode": f"{self.split}/{name}", "steps": steps,
                "source": _fingerprint(self.store, name, self.split)}

    def cached(self, name: str) -> dict[str, np.ndarray] | None:
        return _load(self.path(name), self.meta(name))

    def build(self, name: str) -> dict[str, np.ndarray]:
        if self._ctx is None:
            self._ctx = _context(self.store, self.config)
        arrays = _compute(self.store, self._ctx, name, self.split)
        meta = {**self.meta(name), "keys": sorted(arrays)}
        _write_config(self.folder, self.identity)
        _write(self.path(name), arrays, meta)
        return arrays

    def get(self, name: str) -> dict[str, np.ndarray]:
        arrays = self.cached(name)
        return arrays if arrays is not None else self.build(name)


# ---------------------------------------------------------------------------------------------- public API
def frames_from_store(store_path, camera: str | None = None, episodes: slice = slice(None)):
    """(rgb (N, H, W, 3) uint8, segmentation (N, H, W), instance names) of every step of a store's episodes."""
    store = EpisodeStore(store_path)
    names = store.episodes()[episodes]
    if not names:
        raise StoreError(f"{store_path}: no episode to take frames from")
    attrs = dict(store.open_episode(names[0]).attrs)
    camera = camera or next(k[:-4] for k in sorted(store.array_keys(names[0])) if k.endswith("_rgb"))
    rgb = np.concatenate([store.read_array(n, f"{camera}_rgb") for n in names])
    seg = np.concatenate([store.read_array(n, f"{camera}_segmentation") for n in names])
    instance_names = {int(k): v for k, v in (attrs.get("object_names") or {}).items()}
    return rgb, seg, instance_names


def graph_episode(store_path: str | os.PathLike, episode_name: str, config: SceneGraphConfig,
                  split: str = EPISODES) -> dict[str, np.ndarray]:
    """The scene graph of every step of a stored episode, in `config`'s mode, (T, ...) per observation key.

    Keys are the wrapper's: ``sg_root_crop``, ``sg_node_mask``, ``sg_node_visible``, ``sg_node_bbox``,
    ``sg_node_centroid``, ``sg_node_crop``, ``sg_node_entity``, ``sg_node_last_seen``. Served from the cache;
    on a miss the episode's graph is built (a few ms per step) and cached first.
    """
    cache = _Cache(store_path, config, split)
    if episode_name not in cache.store.episodes(split):
        raise StoreError(f"{cache.store.path} has no episode {split}/{episode_name}; episodes: "
                         f"{cache.store.episodes(split)[:10]}")
    return derive_mode(cache.get(episode_name), memory=config.memory, drop=config.drop)


class _Builder(_Cache):
    """A worker's cache: `run(name)` builds and caches one episode's graphs (`run_on_workers`)."""

    def run(self, name: str) -> str:
        self.build(name)
        return name


def build_graph_cache(store_path: str | os.PathLike, config: SceneGraphConfig, workers: int = 1,
                      split: str = EPISODES, progress: bool = False) -> dict[str, Any]:
    """Build the graphs of every episode of `split` not yet cached for `config` (resumable: a complete, current
    cache file is kept). Workers are spawned processes, each with its own perception stack, which die with this one.

    Returns ``{"path", "episodes", "built", "cached", "removed_tmp"}`` (temporary files of writers that are gone).
    """
    if workers < 1:
        raise ValueError(f"workers={workers}: use at least 1 process")
    cache = _Cache(store_path, config, split)
    removed = _remove_stale_tmp(cache.files)
    names = cache.store.episodes(split)
    todo = [n for n in names if not _is_current(cache.path(n), cache.meta(n))]
    bar = tqdm(total=len(names), initial=len(names) - len(todo), desc="scene graphs", unit="ep",
               disable=not progress)
    if workers == 1 or len(todo) <= 1:
        for name in todo:
            cache.build(name)
            bar.update(1)
    else:
        for _ in run_on_workers(_Builder, (str(cache.store.path), config, split), [(n,) for n in todo], workers):
            bar.update(1)
    bar.close()
    return {"path": str(cache.folder), "episodes": len(names), "built": len(todo), "cached": len(names) - len(todo),
            "removed_tmp": removed}
