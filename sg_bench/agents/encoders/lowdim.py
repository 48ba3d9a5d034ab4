"""Low-dimensional observations (proprio, privileged state) through an MLP."""

from __future__ import annotations

import math

import torch
from torch import nn


def mlp(d_in: int, hidden: int, d_out: int, layers: int = 2) -> nn.Sequential:
    mods, d = [], d_in
    for _ in range(layers - 1):
        mods += [nn.Linear(d, hidden), nn.Mish()]
        d = hidden
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


def flat_dim(shapes: dict[str, tuple[int, ...]], keys) -> int:
    missing = [k for k in keys if k not in shapes]
    if missing:
        raise KeyError(f"observation keys {missing} are missing; the data has {sorted(shapes)}")
    return sum(math.prod(shapes[k]) for k in keys)


def concat_lowdim(obs: dict[str, torch.Tensor], keys) -> torch.Tensor:
    """{key: (B, To, *D)} -> (B, To, sum D)."""
    return torch.cat([obs[k].flatten(2) for k in keys], dim=-1)


class LowDimEncoder(nn.Module):
    """obs {key: (B, To, D_k)} normalised -> (B, To, out_dim)."""

    def __init__(self, cfg, keys, shapes):
        super().__init__()
        self.keys = tuple(keys)
        self.out_dim = cfg.out_dim
        self.net = mlp(flat_dim(shapes, self.keys), cfg.hidden, cfg.out_dim)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.net(concat_lowdim(obs, self.keys))
