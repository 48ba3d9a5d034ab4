"""The transformer diffusion head of PTP (Torne et al. 2025, after Diffusion Policy's transformer variant).

The noisy action window (past and future actions) are the query tokens of a transformer decoder; the memory is
the diffusion-step token followed by one token per observation frame of the long history.
"""

from __future__ import annotations

import torch
from torch import nn

from sg_bench.agents.diffusion.unet import SinusoidalPosEmb


class TransformerDenoiser(nn.Module):
    """forward(sample (B, W, A), timestep (B,), cond_tokens (B, To, C)) -> (B, W, A)."""

    def __init__(self, action_dim: int, cond_dim: int, window: int, n_cond: int, width: int = 256,
                 layers: int = 4, heads: int = 4, dropout: float = 0.0):
        super().__init__()
        self.action_in = nn.Linear(action_dim, width)
        self.cond_in = nn.Linear(cond_dim, width)
        self.step = nn.Sequential(SinusoidalPosEmb(width), nn.Linear(width, width), nn.Mish())
        self.pos = nn.Parameter(torch.zeros(1, window, width))
        self.cond_pos = nn.Parameter(torch.zeros(1, n_cond + 1, width))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.cond_pos, std=0.02)
        layer = nn.TransformerDecoderLayer(width, heads, 4 * width, dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, action_dim)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, cond_tokens: torch.Tensor) -> torch.Tensor:
        x = self.action_in(sample) + self.pos
        memory = torch.cat([self.step(timestep)[:, None], self.cond_in(cond_tokens)], dim=1) + self.cond_pos
        return self.head(self.norm(self.decoder(x, memory)))
