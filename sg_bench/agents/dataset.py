"""Training data for an agent: the observations it needs for every step of every stored demo, windows, statistics.

Stored arrays (``proprio``, ``action``, cameras) are read from the episode store. The graph keys come from the
offline graph pass (`sg_bench.data.graph_cache.graph_episode`: the wrapper's own per-step code over the stored
frames, cached in the store, in the preset's mode). The privileged ``state`` of ``obs_mode="state"`` is rebuilt by
the stored object poses when the task adds no extras to them and their frame is the world's (checked against a real
reset), else by replay (in the agent's ``obs.state_frame``): the
env is reset with the episode's seed and stepped with its stored actions, each step checked against the stored
proprio so that a diverging replay is an error, not silent bad data; a replay is cached beside the store
(``<store>.agent_cache/``), keyed by the episode and the package version.

Windows follow Diffusion Policy's sampler (`sg_bench.data.dataset.EpisodeWindows`): for the current step ``t`` the
observations of steps ``t - To + 1 .. t`` and the actions of steps ``t - e .. t - e + W - 1`` (``e`` =
``exec_offset``, ``W`` = ``window``), steps outside the episode repeating its first or last one.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

import sg_bench  # noqa: F401  (registers the env ids)
from sg_bench.agents.config import AgentConfig
from sg_bench.agents.encoders.scene_graph import graph_keys
from sg_bench.agents.frames import BASE_POSE_AT, centroids_in_base_frame
from sg_bench.data.graph_cache import SceneGraphConfig, graph_episode
from sg_bench.data.store import EpisodeStore
from sg_bench.envs import proprio_parts
from sg_bench.errors import ConfigError
from sg_bench.tiers import get_tier
from sg_bench.wrappers import SceneGraphObservation

REPLAY_ATOL = 1e-4


def store_fingerprint(store: EpisodeStore, names: list[str]) -> str:
    """What a checkpoint was trained on: `EpisodeStore.fingerprint` (metadata, episodes and their chunk checksums)."""
    return store.fingerprint(names)


def windows_of(steps: int, cfg: AgentConfig) -> int:
    """The training windows of an episode of `steps` steps: one per current step whose executed actions lie in it."""
    d = cfg.diffusion
    return max(steps - 1 - (d.window - d.exec_offset - d.n_action_steps) + 1, 0)


def count_train_windows(path: str | os.PathLike, cfg: AgentConfig, max_episodes: int | None = None) -> int:
    """How many training windows `TrainingData(path, cfg)` holds, from the episodes' checked lengths alone (no
    array is read): what a tier's epoch budget (`sg_bench.tiers.Budget`) counts."""
    store = EpisodeStore(path)
    names = store.episodes()[:max_episodes]
    train = names[:max(len(names) - cfg.train.val_episodes, 0)]
    return sum(windows_of(store.episode_length(n), cfg) for n in train)


def with_budget(cfg: AgentConfig, path: str | os.PathLike | None, max_episodes: int | None = None) -> AgentConfig:
    """`cfg` with its tier's training budget resolved for the store at `path` (an epoch budget counts its
    training windows; a fixed one, no store yet, or a store without a training window keeps the tier's steps)."""
    tier = get_tier(cfg.tier)
    budget = tier.budget_for(cfg.encoder.kind == "lowdim")
    if budget.epochs is None or path is None or not (Path(path) / "zarr.json").exists():
        return cfg
    windows = count_train_windows(path, cfg, max_episodes)
    if windows < 1:  # too few episodes to hold some out: `TrainingData` refuses the store and says why
        return cfg
    return with_windows(cfg, windows)


def with_windows(cfg: AgentConfig, windows: int) -> AgentConfig:
    """`cfg` with its tier's training budget resolved for a store of `windows` training windows (>= 1)."""
    budget = get_tier(cfg.tier).budget_for(cfg.encoder.kind == "lowdim")
    steps = budget.resolve(windows, cfg.train.batch_size)
    return replace(cfg, train=replace(cfg.train, steps=steps, warmup_steps=min(cfg.train.warmup_steps, steps),
                                      eval_every=budget.eval_every(steps, cfg.train.eval_every)))


def graph_wrapper_kwargs(cfg: AgentConfig) -> dict:
    """The wrapper kwargs the agent's eval env uses (its graph mode)."""
    return dict(cfg.obs.graph)


def state_env_kwargs(cfg: AgentConfig) -> dict[str, Any]:
    """The env kwargs that give the agent's privileged state its frame (``obs.state_frame``): none for the world's."""
    return {"state_frame": cfg.obs.state_frame} if cfg.obs.state_frame != "world" else {}


def _make_env(env_id: str, cfg: AgentConfig, **kwargs) -> gym.Env:
    """`gym.make` with the state frame's kwargs; an env without a base frame is a `ConfigError` saying so."""
    frame = state_env_kwargs(cfg)
    try:
        return gym.make(env_id, **(kwargs | frame))
    except TypeError as exc:
        if frame and "state_frame" in str(exc):
            raise ConfigError(f"obs.state_frame={cfg.obs.state_frame!r}: {env_id} has no robot base frame (the Spot "
                              "tasks take state_frame); use obs.state_frame=world") from None
        raise


def make_eval_env(cfg: AgentConfig, env_id: str, env_kwargs: dict | None = None, image_size: int = 128) -> gym.Env:
    """The env stack an agent needs: the raw env (``obs_mode``, the state in ``obs.state_frame``), or
    `SceneGraphObservation` with the preset's kwargs."""
    kwargs = dict(env_kwargs or {})
    if cfg.obs.obs_mode == "rgbd":
        kwargs["image_size"] = image_size
    env = _make_env(env_id, cfg, obs_mode=cfg.obs.obs_mode, **kwargs)
    if cfg.obs.scene_graph:
        env = SceneGraphObservation(env, **graph_wrapper_kwargs(cfg))
    return env


def replay_env(store: EpisodeStore, cfg: AgentConfig | None = None) -> gym.Env:
    """The env a replay steps: the dataset's env in state mode (privileged state, no rendering), its state in the
    frame of `cfg`'s ``obs.state_frame`` when given."""
    meta = store.meta
    kwargs = dict(meta.get("env_kwargs") or {})
    if cfg is None:
        return gym.make(meta["env_id"], obs_mode="state", **kwargs)
    return _make_env(meta["env_id"], cfg, obs_mode="state", **kwargs)


def replay_episode(store: EpisodeStore, name: str, keys: tuple[str, ...], env: gym.Env) -> dict[str, np.ndarray]:
    """Rebuild observation `keys` (T, ...) of a stored episode by stepping `env` (`replay_env`) with the actions
    it executed: ``executed_action`` in a noisy-execution store (`sg-bench collect --action-noise`, whose
    ``action`` is the expert's label), else ``action``."""
    group = store.open_episode(name)
    seed = int(group.attrs["seed"])
    actions = store.read_array(name, "executed_action" if "executed_action" in group.array_keys() else "action")
    proprio = store.read_array(name, "proprio")
    obs, _ = env.reset(seed=seed)
    out: dict[str, list] = {k: [] for k in keys}
    for t, action in enumerate(actions):
        if not np.allclose(obs["proprio"], proprio[t], atol=REPLAY_ATOL):
            raise RuntimeError(f"{store.path}/{name}: the replay of the stored actions left the stored trajectory at "
                               f"step {t} (max |proprio diff| {np.abs(obs['proprio'] - proprio[t]).max():.2e}); the "
                               "env changed since collection: collect the dataset again")
        for k in keys:
            out[k].append(obs[k])
        obs, *_ = env.step(action)
    return {k: np.stack(v) for k, v in out.items()}


class TrainingData:
    """Every step of every demo as in-memory arrays, split into training and held-out episodes.

    Args:
        path: the episode store.
        cfg: the agent config (its observation keys, horizons and ``train.val_episodes``).
        max_episodes: use only the first this many episodes (by name), e.g. for a smaller-data run.
    """

    def __init__(self, path: str | os.PathLike, cfg: AgentConfig, max_episodes: int | None = None,
                 progress: bool = False):
        self.path, self.cfg = Path(path), cfg
        self.store = EpisodeStore(path)
        names = self.store.episodes()[:max_episodes]
        n_val = cfg.train.val_episodes
        if len(names) <= n_val:
            raise ValueError(f"{path} holds {len(names)} episodes; need more than val_episodes={n_val}")
        self.fingerprint = store_fingerprint(self.store, names)
        self.env_id = self.store.meta["env_id"]
        self.env_kwargs = dict(self.store.meta.get("env_kwargs") or {})
        self.image_size = int(self.store.meta.get("image_size", 128))
        self.keys = self._keys(cfg)
        self._envs: dict[str, gym.Env] = {}
        episodes = []
        # What the agent reads of each demo, prepared once: low-dim arrays, frames, or the state / graph replay
        for name in _progress(names, progress, f"reading {cfg.method}'s inputs from the demos"):
            episodes.append(self._episode(name))
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        self.names = names
        self.train_eps, self.val_eps = episodes[:len(names) - n_val], episodes[len(names) - n_val:]
        self.shapes = {k: tuple(v.shape[1:]) for k, v in episodes[0].items()}

    @staticmethod
    def _keys(cfg: AgentConfig) -> tuple[str, ...]:
        keys = list(cfg.obs.lowdim_keys)
        if cfg.encoder.kind == "rgb":
            keys += list(cfg.obs.image_keys) or ["*_rgb"]
        if cfg.encoder.kind == "scene_graph":
            keys += graph_keys(cfg.obs.graph)
        return tuple(keys)

    def _episode(self, name: str) -> dict[str, np.ndarray]:
        group = self.store.open_episode(name)
        stored = set(group.array_keys())
        arrays = {"action": self.store.read_array(name, "action")}
        keys = [k for k in self.keys if k != "*_rgb"] + (sorted(k for k in stored if k.endswith("_rgb"))
                                                         if "*_rgb" in self.keys else [])
        # a stored state in another frame than the agent's is rebuilt in its frame
        stored_frame = self.env_kwargs.get("state_frame", "world")
        turned = bool(state_env_kwargs(self.cfg)) and stored_frame != self.cfg.obs.state_frame
        frame = self.cfg.obs.state_frame if turned else stored_frame
        rebuilt = [k for k in keys if k not in stored or (k == "state" and turned)]
        for k in keys:
            if k not in rebuilt:
                arrays[k] = self.store.read_array(name, k)
        graph = [k for k in rebuilt if k.startswith("sg_")]
        if graph:
            arrays.update({k: v for k, v in graph_episode(self.path, name, self.graph_config).items() if k in graph})
        state = tuple(k for k in rebuilt if not k.startswith("sg_"))
        if state == ("state",) and frame == "world" and self._state_is_stored_poses(name):  # world poses only
            pos, quat = self.store.read_array(name, "object_pos"), self.store.read_array(name, "object_quat")
            arrays["state"] = np.concatenate([pos, quat], axis=2).reshape(len(pos), -1).astype(np.float32)
        elif state:
            arrays.update(self._cached_replay(name, "state", state))
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise KeyError(f"{self.path}/{name}: no {missing} in the store, its graph or its replay")
        return arrays

    def _state_is_stored_poses(self, name: str) -> bool:
        """Whether ``state`` is just the stored object poses (no task extras): checked once against a real reset."""
        if not hasattr(self, "_poses_only"):
            env = replay_env(self.store)
            seed = int(self.store.open_episode(name).attrs["seed"])
            obs, _ = env.reset(seed=seed)
            env.close()
            pos, quat = self.store.read_array(name, "object_pos", sel=slice(0, 1)), \
                self.store.read_array(name, "object_quat", sel=slice(0, 1))
            poses = np.concatenate([pos[0], quat[0]], axis=1).ravel()
            self._poses_only = poses.shape == obs["state"].shape and np.allclose(poses, obs["state"], atol=1e-5)
        return self._poses_only

    @property
    def graph_config(self) -> SceneGraphConfig:
        """The offline graph pass's config: the eval wrapper's kwargs (`graph_wrapper_kwargs`)."""
        return SceneGraphConfig(**graph_wrapper_kwargs(self.cfg))

    def _cached_replay(self, name: str, kind: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
        group = self.store.open_episode(name)
        frame = [state_env_kwargs(self.cfg)] if state_env_kwargs(self.cfg) else []  # the world's: the tags as before
        tag = hashlib.sha256(json.dumps([self.store.meta.get("env_id"), self.store.meta.get("env_kwargs"),
                                         self.store.meta.get("image_size"), int(group.attrs["steps"]),
                                         int(group.attrs["seed"]), kind, sg_bench.__version__, *frame],
                                        default=str).encode()).hexdigest()[:12]
        cache = Path(f"{self.path}.agent_cache") / kind / f"{name}-{tag}.npz"
        if cache.exists():
            with np.load(cache) as z:
                if all(k in z for k in keys):
                    return {k: z[k] for k in keys}
        if kind not in self._envs:
            self._envs[kind] = replay_env(self.store, self.cfg)
        arrays = replay_episode(self.store, name, keys, self._envs[kind])
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, cache)
        return {k: arrays[k] for k in keys}

    # ------------------------------------------------------------ statistics
    def stats(self) -> dict[str, dict[str, np.ndarray]]:
        """min/max per dimension over the training episodes: action, low-dim keys, node centroids (present nodes)."""
        out = {}
        for key in ("action", *self.cfg.obs.lowdim_keys):
            data = np.concatenate([e[key].reshape(len(e[key]), -1) for e in self.train_eps]).astype(np.float64)
            out[key] = {"min": data.min(0).reshape(self.shapes[key]), "max": data.max(0).reshape(self.shapes[key])}
        if self.cfg.obs.proprio_drop:
            out["proprio"]["keep"] = self.proprio_keep()
        if self.cfg.obs.state_symlog:
            out["state"]["symlog"] = np.float64(self.cfg.obs.state_symlog)
        if self.cfg.encoder.kind == "scene_graph":
            at = self.base_pose_at() if self.cfg.obs.centroid_frame == "body" else None
            pts = np.concatenate([self._centroids(e, at)[e["sg_node_mask"] > 0] for e in self.train_eps])
            if len(pts) == 0:
                raise ValueError(f"{self.path}: no graph node was ever present; the graph is empty")
            out["sg_node_centroid"] = {"min": pts.min(0), "max": pts.max(0)}
            if at is not None:
                out["sg_node_centroid"][BASE_POSE_AT] = np.int64(at)
            if self.cfg.obs.centroid_symlog:
                out["sg_node_centroid"]["symlog"] = np.float64(self.cfg.obs.centroid_symlog)
        return out

    @staticmethod
    def _centroids(episode: dict[str, np.ndarray], at: int | None) -> np.ndarray:
        """An episode's node centroids as the agent reads them: the world's, or the base frame's (`at`)."""
        if at is None:
            return episode["sg_node_centroid"]
        return centroids_in_base_frame(*(torch.as_tensor(episode[k]) for k in ("sg_node_centroid", "sg_node_mask",
                                                                                "proprio")), at).numpy()

    def base_pose_at(self) -> int:
        """Where the base's odometry pose (x, y, yaw) sits in ``proprio`` (its ``base_pose`` part)."""
        parts = proprio_parts(self.env_id, self.env_kwargs) or ()
        names = [name for name, _ in parts]
        if "base_pose" not in names:
            raise ConfigError(f"obs.centroid_frame='body': {self.env_id}'s proprio has no base_pose part (its parts: "
                              f"{names or 'unnamed'}); the base frame needs a mobile base (the Spot tasks), use "
                              "obs.centroid_frame=world")
        return sum(size for _, size in parts[:names.index("base_pose")])

    def proprio_keep(self) -> np.ndarray:
        """(D,) bool: the ``proprio`` dimensions the agent sees: all but the parts named in ``obs.proprio_drop``."""
        parts = proprio_parts(self.env_id, self.env_kwargs)
        if parts is None:
            raise ConfigError(f"obs.proprio_drop: {self.env_id} does not name the parts of its proprio "
                              "(`proprio_parts()`); drop none for it")
        drop = self.cfg.obs.proprio_drop
        unknown = sorted(set(drop) - {name for name, _ in parts})
        if unknown:
            raise ConfigError(f"obs.proprio_drop names {unknown}, not parts of {self.env_id}'s proprio; its parts are "
                              f"{[name for name, _ in parts]}")
        keep = np.concatenate([np.full(size, name not in drop) for name, size in parts])
        if keep.shape != self.shapes["proprio"]:
            raise ValueError(f"{self.env_id}'s proprio parts add up to {keep.shape}, the store's proprio is "
                             f"{self.shapes['proprio']}: collect the dataset again")
        return keep

    # --------------------------------------------------------------- windows
    def window_index(self, split: str = "train") -> np.ndarray:
        """(n, 2) (episode, current step t) of every window of the split."""
        rows = [(e, t) for e, ep in enumerate(self._split(split))
                for t in range(windows_of(len(ep["action"]), self.cfg))]
        return np.array(rows, dtype=np.int64).reshape(-1, 2)

    def _split(self, split: str) -> list[dict[str, np.ndarray]]:
        if split not in ("train", "val"):
            raise ValueError(f"split={split!r}: use 'train' or 'val'")
        return self.train_eps if split == "train" else self.val_eps

    def batch(self, rows: np.ndarray, split: str = "train") -> dict[str, torch.Tensor]:
        """Windows for `rows` (B, 2): observations (B, To, ...) and ``action`` (B, W, A)."""
        d = self.cfg.diffusion
        eps = self._split(split)
        out: dict[str, list] = {}
        for e, t in rows:
            ep = eps[e]
            n = len(ep["action"])
            obs_steps = np.clip(np.arange(t - d.n_obs_steps + 1, t + 1), 0, n - 1)
            act_steps = np.clip(np.arange(t - d.exec_offset, t - d.exec_offset + d.window), 0, n - 1)
            for k, v in ep.items():
                out.setdefault(k, []).append(v[act_steps] if k == "action" else v[obs_steps])
        return {k: torch.as_tensor(np.stack(v)) for k, v in out.items()}


def _progress(items, enabled: bool, desc: str):
    return tqdm(items, desc=desc, unit="episode") if enabled else items
