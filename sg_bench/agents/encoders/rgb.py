"""Cameras through torchvision's ResNet-18 with GroupNorm, trained from scratch (Diffusion Policy's image encoder).

One ResNet per camera, random crops of `crop_fraction` of the side in training (a different crop per sample) and the
centre crop of the same size at test, then the low-dim keys. The last feature map is pooled either globally
(``pool="avg"``, torchvision's) or by a spatial softmax (``pool="spatial_softmax"``, Diffusion Policy's and
robomimic's): `keypoints` 1x1-conv heat maps, each turned into its expected image position, so the features say
*where* things are, which a global average throws away.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import resnet18
from torchvision.models.resnet import BasicBlock
from torchvision.transforms import v2

from sg_bench.agents.encoders.lowdim import concat_lowdim, flat_dim, mlp


def _group_norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, c // 16), c)


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) -> (N, 2K): a 1x1 conv to K heat maps, a softmax over each map's pixels (with a learned
    temperature) and the expected (x, y) in [-1, 1] under it."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        maps = self.conv(x).flatten(2) / self.log_temperature.exp()  # (N, K, H*W)
        attention = maps.softmax(dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=x.device), torch.linspace(-1, 1, w, device=x.device),
                                indexing="ij")
        grid = torch.stack([xs.flatten(), ys.flatten()], dim=-1)  # (H*W, 2)
        return (attention @ grid).flatten(1)


def resnet18_gn(width: int = 64, stages: int = 4, pool: str = "avg", keypoints: int = 32) -> tuple[nn.Module, int]:
    """ResNet-18, GroupNorm (16 channels a group) instead of BatchNorm, no classifier: (N, 3, H, W) -> (N, F), and F.

    ``width=64`` with all four stages and the average pool is torchvision's `resnet18` itself (F = 512); a narrower
    base width (the quick tier's 16: 1/16 of the FLOPs) keeps ResNet-18's topology (stem, stages of two torchvision
    `BasicBlock`s, strides 1/2/2/2) with every stage's channels scaled, which torchvision's constructor cannot do for
    basic blocks. `stages` < 4 ends the trunk early; `pool` is ``"avg"`` (F = channels of the last stage) or
    ``"spatial_softmax"`` (F = 2 * `keypoints`).
    """
    if width == 64 and stages == 4 and pool == "avg":
        net = resnet18(weights=None, norm_layer=_group_norm)
        net.fc = nn.Identity()
        return net, 512
    channels = width * 2 ** (stages - 1)
    head = (SpatialSoftmax(channels, keypoints), 2 * keypoints) if pool == "spatial_softmax" else \
        (nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten()), channels)
    layers: list[nn.Module] = [nn.Conv2d(3, width, 7, 2, 3, bias=False), _group_norm(width), nn.ReLU(inplace=True),
                               nn.MaxPool2d(3, 2, 1)]
    inplanes = width
    for i, stride in enumerate((1, 2, 2, 2)[:stages]):
        planes = width * 2 ** i
        down = None
        if stride != 1 or inplanes != planes:
            down = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), _group_norm(planes))
        layers += [BasicBlock(inplanes, planes, stride, down, norm_layer=_group_norm),
                   BasicBlock(planes, planes, norm_layer=_group_norm)]
        inplanes = planes
    return nn.Sequential(*layers, head[0]), head[1]


class RgbEncoder(nn.Module):
    """obs {cam_rgb: (B, To, H, W, 3) uint8, lowdim: (B, To, D)} -> (B, To, out_dim)."""

    def __init__(self, cfg, image_keys, lowdim_keys, shapes):
        super().__init__()
        self.image_keys, self.lowdim_keys = tuple(image_keys), tuple(lowdim_keys)
        side = shapes[self.image_keys[0]][0]
        self.crop = max(8, int(round(cfg.crop_fraction * side)))
        self.random_crop, self.center_crop = v2.RandomCrop(self.crop), v2.CenterCrop(self.crop)
        nets = {k: resnet18_gn(cfg.resnet_width, cfg.stages, cfg.pool, cfg.keypoints) for k in self.image_keys}
        self.nets = nn.ModuleDict({k: net for k, (net, _) in nets.items()})
        self.channels_last = cfg.channels_last
        if self.channels_last:
            self.nets.to(memory_format=torch.channels_last)
        d_low = flat_dim(shapes, self.lowdim_keys) if self.lowdim_keys else 0
        self.out_dim = cfg.out_dim
        self.head = mlp(sum(f for _, f in nets.values()) + d_low, cfg.hidden, cfg.out_dim)

    def _prepare(self, images: torch.Tensor) -> torch.Tensor:
        """(N, H, W, 3) uint8 -> (N, 3, crop, crop) float in [0, 1]."""
        x = images.permute(0, 3, 1, 2).float() / 255.0
        x = torch.stack([self.random_crop(img) for img in x]) if self.training else self.center_crop(x)
        return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        feats = []
        for key in self.image_keys:
            img = obs[key]
            b, t = img.shape[:2]
            feats.append(self.nets[key](self._prepare(img.flatten(0, 1))).view(b, t, -1))
        if self.lowdim_keys:
            feats.append(concat_lowdim(obs, self.lowdim_keys))
        return self.head(torch.cat(feats, dim=-1))
