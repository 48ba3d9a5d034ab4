"""Frozen node appearance: the crop CNN pretrained once per run on the store's own crops, then frozen.

With ``EncoderConfig.appearance="frozen"`` the scene-graph encoder's ``e_i`` comes from a `CropCNN` that is not
trained with the policy. Before the policy trains, the CNN is fit as the encoder half of a crop autoencoder on the
training episodes' crops (every present node's last-seen crop and the root's whole-image crop): no label, no
state, nothing the policy does not see. It is then frozen, and every crop of the demos is encoded once
(`encode_crops`), so a training step reads cached features instead of running a CNN forward and backward over
hundreds of crops. At test time the same frozen CNN encodes the wrapper's crops. The paper's ``e_i`` is frozen too
(DINOv2); this is the CPU-sized stand-in that needs no downloaded weights.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

APPEARANCE_KEYS = ("sg_node_appearance", "sg_root_appearance")
"""The cached features that stand in for ``sg_node_crop`` and ``sg_root_crop`` in training batches."""


class CropDecoder(nn.Module):
    """(M, d) features -> (M, C, C, 3) crops in [-1, 1]: a linear map to a 4x4 grid, then stride-2 transposed convs."""

    def __init__(self, d: int, channels: tuple[int, ...], size: int):
        super().__init__()
        self.side = max(size // 2 ** len(channels), 1)
        chans = tuple(reversed(channels))
        self.fc = nn.Linear(d, chans[0] * self.side * self.side)
        mods = []
        for c_in, c_out in zip(chans, (*chans[1:], 3), strict=True):
            mods += [nn.ConvTranspose2d(c_in, c_out, 4, 2, 1)]
            if c_out != 3:
                mods += [nn.GroupNorm(max(1, c_out // 8), c_out), nn.Mish()]
        self.net = nn.Sequential(*mods)
        self.c0 = chans[0]
        self.size = size

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.fc(z).view(len(z), self.c0, self.side, self.side)
        x = torch.tanh(self.net(x))
        if x.shape[-1] != self.size:
            x = nn.functional.interpolate(x, size=(self.size, self.size), mode="bilinear", align_corners=False)
        return x


def training_crops(episodes: list[dict[str, np.ndarray]], limit: int, seed: int) -> np.ndarray:
    """(M, C, C, 3) uint8: up to `limit` crops drawn without replacement from the episodes' present node crops and
    their root crops (a seeded draw)."""
    pools = []
    for ep in episodes:
        pools.append(ep["sg_node_crop"][ep["sg_node_mask"] > 0])
        pools.append(ep["sg_root_crop"])
    crops = np.concatenate(pools)
    if len(crops) > limit:
        crops = crops[np.sort(np.random.default_rng(seed).choice(len(crops), limit, replace=False))]
    return crops


def pretrain_crop_cnn(cnn: nn.Module, crops: np.ndarray, channels: tuple[int, ...], *, steps: int, seed: int,
                      batch_size: int = 128, lr: float = 1e-3) -> list[float]:
    """Fit `cnn` (a `CropCNN`) in place as the encoder of a crop autoencoder (mean squared reconstruction error in
    [-1, 1] pixels, AdamW with a cosine decay) on `crops` (M, C, C, 3) uint8; returns the loss every 50 steps."""
    if len(crops) == 0:
        raise ValueError("no crop to pretrain the appearance encoder on: no node was ever present in the demos")
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        decoder = CropDecoder(cnn.net[-1].out_features, channels, crops.shape[1])
    params = [*cnn.parameters(), *decoder.parameters()]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-6)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    data = torch.as_tensor(crops)
    cnn.train()
    losses = []
    for step in range(steps):
        x = data[torch.randint(len(data), (min(batch_size, len(data)),), generator=gen)]
        target = x.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        loss = nn.functional.mse_loss(decoder(cnn(x)), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == steps - 1:
            losses.append(loss.item())
    cnn.eval()
    return losses


@torch.no_grad()
def encode_crops(cnn: nn.Module, crops: np.ndarray, chunk: int = 512) -> np.ndarray:
    """(..., C, C, 3) uint8 crops -> (..., d) float32 features of the frozen `cnn`, in eval mode."""
    lead, flat = crops.shape[:-3], crops.reshape(-1, *crops.shape[-3:])
    was = cnn.training
    cnn.eval()
    out = [cnn(torch.as_tensor(flat[i:i + chunk])) for i in range(0, len(flat), chunk)]
    cnn.train(was)
    d = cnn.net[-1].out_features
    feats = torch.cat(out).numpy() if out else np.zeros((0, d), np.float32)
    return feats.reshape(*lead, d).astype(np.float32)


def cache_appearance(episodes: list[dict[str, np.ndarray]], cnn: nn.Module) -> None:
    """Replace each episode's ``sg_node_crop`` / ``sg_root_crop`` by the frozen `cnn`'s features
    (``sg_node_appearance`` (T, N, d), zero where no node is present; ``sg_root_appearance`` (T, d))."""
    for ep in episodes:
        mask = ep["sg_node_mask"] > 0
        node = np.zeros((*mask.shape, cnn.net[-1].out_features), np.float32)
        node[mask] = encode_crops(cnn, ep["sg_node_crop"][mask])
        ep["sg_node_appearance"] = node
        ep["sg_root_appearance"] = encode_crops(cnn, ep["sg_root_crop"])
        del ep["sg_node_crop"], ep["sg_root_crop"]


def prepare_frozen_appearance(encoder: nn.Module, cfg, episodes: list[dict[str, np.ndarray]], path) -> float:
    """Give `encoder` (a `SceneGraphEncoder` with ``appearance="frozen"``) its frozen crop CNN and cache its
    features in `episodes` (the training and held-out demos, in place).

    The CNN is pretrained on the training episodes' crops (``episodes`` ordered training first: the first
    ``len(episodes) - cfg.train.val_episodes``) and saved to `path` with its losses beside it
    (``path.with_suffix(".json")``); a run that resumes loads it from there. Returns the CPU seconds it took.
    """
    import json
    import time
    from pathlib import Path

    path = Path(path)
    c0 = time.process_time()
    cnn = encoder.crop_cnn
    if path.exists():
        cnn.load_state_dict(torch.load(path, weights_only=True))
    else:
        e = cfg.encoder
        train_eps = episodes[:len(episodes) - cfg.train.val_episodes]
        crops = training_crops(train_eps, limit=50_000, seed=cfg.train.seed)
        cnn.requires_grad_(True)
        losses = pretrain_crop_cnn(cnn, crops, tuple(e.crop_channels), steps=e.appearance_steps,
                                   seed=cfg.train.seed + 3)
        tmp = path.with_suffix(".tmp")
        torch.save(cnn.state_dict(), tmp)
        path.with_suffix(".json").write_text(json.dumps(
            {"crops": len(crops), "steps": e.appearance_steps, "loss_every_50": losses,
             "cpu_s": time.process_time() - c0}))
        tmp.replace(path)
    cnn.requires_grad_(False)
    cnn.eval()
    cache_appearance(episodes, cnn)
    return time.process_time() - c0
