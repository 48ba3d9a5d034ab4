"""Evaluation: roll an agent out in the env stack it needs, on seeds disjoint from the training seeds.

Demos are collected from seeds 0, 1, ...; evaluation seeds start at `EVAL_SEED` (100000,
`sg_bench.envs.rollout`), so no evaluation episode repeats a training scene. One record per episode, from the one
episode loop (`sg_bench.envs.rollout`). With ``workers=N`` and the agent's checkpoint the episodes run on N
spawned processes (`sg_bench.processes.run_on_workers`), each loading the checkpoint once on one torch thread.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from tqdm import tqdm

from sg_bench.agents.dataset import make_eval_env
from sg_bench.agents.diffusion import DiffusionAgent
from sg_bench.envs.rollout import EVAL_SEED, run_episode, run_episodes
from sg_bench.errors import ConfigError


def _record(agent: DiffusionAgent, env: gym.Env, env_id: str, seed: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    rec = run_episode(env, agent, seed)
    return {"method": agent.cfg.method, "tier": agent.cfg.tier, "env_id": env_id, "seed": seed,
            "success": bool(rec.success), "subtasks_completed": int(rec.subtasks_completed),
            "steps": int(rec.steps), **{k: round(v, 3) for k, v in rec.ms_per_step().items()},
            "wall_s": round(time.perf_counter() - t0, 3),
            "checkpoint_step": getattr(agent, "checkpoint_step", None)}


class _AgentEpisodes:
    """An agent and the env stack it needs: `run(seed)` is one record. Built from the agent itself (here) or,
    in a worker, from its checkpoint on one torch thread."""

    def __init__(self, agent: DiffusionAgent | str, env_id: str, env_kwargs: dict | None, image_size: int):
        if not isinstance(agent, DiffusionAgent):
            torch.set_num_threads(1)
            agent = DiffusionAgent.from_checkpoint(agent, env_id=env_id)
        self.agent, self.env_id = agent, env_id
        self.env = make_eval_env(agent.cfg, env_id, env_kwargs, image_size)
        agent.eval()

    def run(self, seed: int) -> dict[str, Any]:
        return _record(self.agent, self.env, self.env_id, seed)

    def close(self) -> None:
        self.env.close()


def children_cpu_s() -> float:
    """CPU seconds of this process's finished (waited-for) children: worker pools count once they are shut down."""
    t = os.times()
    return t.children_user + t.children_system


def evaluate(agent: DiffusionAgent, env_id: str | None = None, episodes: int = 50, seed: int = EVAL_SEED, *,
             env_kwargs: dict | None = None, image_size: int | None = None, threads: int = 1,
             progress: bool = True, workers: int = 1, checkpoint: str | os.PathLike | None = None
             ) -> list[dict[str, Any]]:
    """Run `episodes` episodes on seeds ``seed, seed + 1, ...``; returns one dict per episode, in seed order.

    The env id, kwargs and image size default to the agent's training dataset. Each record: seed, success,
    subtasks_completed, steps, policy_ms (per step, amortised over chunks), env_ms, perception_ms, method, tier.
    ``workers=N > 1`` runs them on N processes, each loading `checkpoint`, which must hold the weights `agent`
    acts with (a snapshot of them): a record depends on its seed only (it fixes the scene and the sampling noise),
    not on the process, but for its timings.
    """
    ds = getattr(agent, "dataset", {}) or {}
    env_id = env_id or ds.get("env_id")
    if env_id is None:
        raise ConfigError("no env id: pass env_id, or load the agent with DiffusionAgent.from_checkpoint")
    if ds.get("env_id") and env_id != ds["env_id"]:
        raise ConfigError(f"the agent was trained on {ds['env_id']}, not {env_id}")
    if workers < 1:
        raise ConfigError(f"workers={workers}: use at least 1 process")
    env_kwargs = env_kwargs if env_kwargs is not None else ds.get("env_kwargs")
    image_size = image_size or ds.get("image_size") or 128
    seeds = [seed + k for k in range(episodes)]
    bar = tqdm(total=episodes, desc=f"eval {agent.cfg.method}", unit="ep", disable=not progress)
    records = []
    on_workers = workers > 1 and episodes > 1
    if on_workers and (checkpoint is None or not Path(checkpoint).is_file()):
        raise ConfigError(f"workers={workers} needs the agent's checkpoint file (got {checkpoint}): each worker "
                          "loads its own copy; pass checkpoint=PATH or use workers=1")
    if not on_workers:
        torch.set_num_threads(threads)
    source = str(checkpoint) if on_workers else agent
    try:
        for rec in run_episodes(_AgentEpisodes, (source, env_id, env_kwargs, image_size), [(s,) for s in seeds],
                                workers if on_workers else 1):
            records.append(rec)
            bar.update(1)
    finally:
        bar.close()
    return sorted(records, key=lambda r: r["seed"])
