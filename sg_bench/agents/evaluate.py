"""Evaluation: roll an agent out in the env stack it needs, on seeds disjoint from the training seeds.

Demos are collected from seeds 0, 1, ...; evaluation seeds start at `EVAL_SEED` (100000,
`sg_bench.envs.rollout`), so no evaluation episode repeats a training scene. One record per episode, from the one episode loop (`sg_bench.envs.rollout`).
"""

from __future__ import annotations

import time
from typing import Any

import torch
from tqdm import tqdm

from sg_bench.agents.dataset import make_eval_env
from sg_bench.agents.diffusion import DiffusionAgent
from sg_bench.envs.rollout import EVAL_SEED, run_episode
from sg_bench.errors import ConfigError


def evaluate(agent: DiffusionAgent, env_id: str | None = None, episodes: int = 50, seed: int = EVAL_SEED, *,
             env_kwargs: dict | None = None, image_size: int | None = None, threads: int = 1,
             progress: bool = True) -> list[dict[str, Any]]:
    """Run `episodes` episodes on seeds ``seed, seed + 1, ...``; returns one dict per episode.

    The env id, kwargs and image size default to the agent's training dataset. Each record: seed, success,
    subtasks_completed, steps, policy_ms (per step, amortised over chunks), env_ms, perception_ms, method, tier.
    """
    torch.set_num_threads(threads)
    ds = getattr(agent, "dataset", {}) or {}
    env_id = env_id or ds.get("env_id")
    if env_id is None:
        raise ConfigError("no env id: pass env_id, or load the agent with DiffusionAgent.from_checkpoint")
    if ds.get("env_id") and env_id != ds["env_id"]:
        raise ConfigError(f"the agent was trained on {ds['env_id']}, not {env_id}")
    env = make_eval_env(agent.cfg, env_id, env_kwargs if env_kwargs is not None else ds.get("env_kwargs"),
                        image_size or ds.get("image_size") or 128)
    agent.eval()
    records = []
    for k in tqdm(range(episodes), desc=f"eval {agent.cfg.method}", unit="ep", disable=not progress):
        s = seed + k
        t0 = time.perf_counter()
        rec = run_episode(env, agent, s, on_reset=lambda obs, info, s=s: agent.reset(seed=s))
        records.append({"method": agent.cfg.method, "tier": agent.cfg.tier, "env_id": env_id, "seed": s,
                        "success": bool(rec.success), "subtasks_completed": int(rec.subtasks_completed),
                        "steps": int(rec.steps), **{k: round(v, 3) for k, v in rec.ms_per_step().items()},
                        "wall_s": round(time.perf_counter() - t0, 3),
                        "checkpoint_step": getattr(agent, "checkpoint_step", None)})
    env.close()
    return records
