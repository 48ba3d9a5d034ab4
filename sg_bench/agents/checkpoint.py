"""Agent checkpoints: weights, EMA, normaliser, the resolved config, the package version, the dataset's fingerprint.

A checkpoint is one ``torch.save`` file written under a temporary name and renamed. A training checkpoint also
holds the optimiser, LR scheduler, step, wall time and RNG states so that a run resumes exactly. Loading checks
what it is asked to check (the env, the config) and fails with the reason.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

import sg_bench
from sg_bench.agents.config import AgentConfig, config_from_dict, config_to_dict
from sg_bench.errors import SgBenchError

FORMAT = "sg_bench.agent/1"


class CheckpointError(SgBenchError, ValueError):
    """A checkpoint that cannot be used as asked (another env, config, format, or a missing part)."""


def checkpoint_payload(agent, dataset: dict[str, Any], ema_state: dict | None = None, **training) -> dict[str, Any]:
    """What a checkpoint holds; `training` adds resumable state (optimizer, lr_scheduler, step, rng, wall_s)."""
    return {
        "format": FORMAT,
        "package_version": sg_bench.__version__,
        "config": config_to_dict(agent.cfg),
        "dataset": dict(dataset),
        "shapes": {k: list(v) for k, v in agent.shapes.items()},
        "stats": {k: {s: np.asarray(a).tolist() for s, a in v.items()} for k, v in agent.stats().items()},
        "model": {k: v.detach().clone() for k, v in agent.state_dict().items()},  # a copy: EMA swaps weights in place
        "ema": ema_state,
        **training,
    }


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write `payload` atomically to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike, *, env_id: str | None = None,
                    config: AgentConfig | None = None) -> dict[str, Any]:
    """Load a checkpoint's payload; `env_id` / `config` given must match what it was trained with."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint; train one with `sg-bench train ... --out DIR` "
                              "(it writes DIR/last.pt)")
    payload = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload)
        raise CheckpointError(f"{path} is not an sg_bench agent checkpoint (format {got!r}, want {FORMAT!r})")
    trained_env = payload["dataset"].get("env_id")
    if env_id is not None and env_id != trained_env:
        raise CheckpointError(f"{path} was trained on {trained_env}, not {env_id}: evaluate it on {trained_env} or "
                              f"train on a {env_id} dataset")
    if config is not None:
        saved = payload["config"]
        want = config_to_dict(config)
        diff = sorted(f"{sec}.{k}" if isinstance(want[sec], dict) else sec
                      for sec in want for k in (want[sec] if isinstance(want[sec], dict) else [None])
                      if (want[sec].get(k) if k else want[sec]) != (saved.get(sec, {}).get(k) if k else saved.get(sec)))
        if diff:
            raise CheckpointError(f"{path} was trained with another config (differs in {diff}); use a new --out "
                                  "directory for this config or pass the checkpoint's own config")
    return payload


def config_of(payload: dict[str, Any]) -> AgentConfig:
    return config_from_dict(payload["config"])
