"""Numpy inference of the exported locomotion policy (no torch, no stable-baselines3).

The ``.npz`` file holds: ``obs_mean``, ``obs_var`` (VecNormalize running stats), ``clip_obs``, ``epsilon``,
``n_layers`` and ``w{i}`` / ``b{i}`` (PyTorch layout: out x in) of the actor MLP, ``activation`` (``"elu"``,
``"tanh"`` or ``"relu"``) after every hidden layer and none after the last (the Gaussian mean), ``action_clip``,
and facts for checks: ``obs_dim``, ``policy_dt``, ``action_scale``, ``num_timesteps``; where known, the
``checkpoint`` name and ``training_stages`` (the run's ``stages.jsonl``: the settings of each training start).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

ACTIVATIONS = {
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


class LocomotionPolicy:
    """obs (54,) -> deterministic action (12,), from the exported ``.npz``."""

    def __init__(self, path: str | Path):
        with np.load(path, allow_pickle=False) as f:
            self.obs_mean = f["obs_mean"].astype(np.float64)
            self.obs_std = np.sqrt(f["obs_var"].astype(np.float64) + float(f["epsilon"]))
            self.clip_obs = float(f["clip_obs"])
            self.action_clip = float(f["action_clip"])
            self.activation = str(f["activation"])
            n = int(f["n_layers"])
            self.weights = [f[f"w{i}"].astype(np.float64) for i in range(n)]
            self.biases = [f[f"b{i}"].astype(np.float64) for i in range(n)]
            self.meta = {k: f[k].item() for k in ("obs_dim", "policy_dt", "action_scale", "num_timesteps",
                                                   "checkpoint") if k in f}
            stages = str(f["training_stages"]) if "training_stages" in f else ""
        self._act = ACTIVATIONS[self.activation]
        self.training_stages = [json.loads(line) for line in stages.splitlines() if line.strip()]

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(obs, dtype=np.float64) - self.obs_mean) / self.obs_std, -self.clip_obs,
                       self.clip_obs)

    def act_normalized(self, obs_norm: np.ndarray) -> np.ndarray:
        h = np.asarray(obs_norm, dtype=np.float64)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w.T + b
            if i < last:
                h = self._act(h)
        return np.clip(h, -self.action_clip, self.action_clip)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act_normalized(self.normalize(obs))
