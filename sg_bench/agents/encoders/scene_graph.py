"""The scene-graph encoder of the paper (sec. 3.2): node tokens through a transformer, read out at the root.

Tokens ``[E_scene, E_1 .. E_n]`` with ``E_i = [e_i, MLP(b_i), MLP(c_i)]``: ``e_i`` the node's appearance (a small
CNN over its last-seen crop, learned end to end in the quick tier, or a learned projection of frozen DINOv2
features when the graph kwargs name ``encoder="dinov2:PATH"``, plus an embedding of its entity index), ``b_i``
its 2-D box and ``c_i`` its world-frame centroid (normalised). Learned positional embeddings, a distinct one for the
root; absent nodes are masked out of attention. An MLP maps the root's output, with the low-dim keys, to the
per-step feature.

The ablations are what the graph mode says (`ObsConfig.graph_kwargs`), enforced here as well as in the wrapper:
``drop`` removes the centroid (and box) MLPs from the tokens, and ``memory=False`` (Visible-Objects) attends only
to nodes visible in the current frame, so a changed attribute a mode excludes cannot change the output.
"""

from __future__ import annotations

import torch
from torch import nn

from sg_bench.agents.encoders.appearance import APPEARANCE_KEYS
from sg_bench.agents.encoders.lowdim import concat_lowdim, flat_dim, mlp

ROOT_BBOX = (0.0, 1.0, 0.0, 1.0)
GRAPH_KEYS = ("sg_root_crop", "sg_node_mask", "sg_node_visible", "sg_node_bbox", "sg_node_centroid", "sg_node_crop",
              "sg_node_entity")


def graph_keys(graph_kwargs: dict) -> tuple[str, ...]:
    """The graph keys the encoder reads: crops (learned end to end) or, with ``encoder="dinov2:PATH"`` in the
    graph kwargs, the frozen DINOv2 embeddings (``sg_root_embedding``, ``sg_node_embedding``)."""
    if str(graph_kwargs.get("encoder", "crop")).startswith("dinov2:"):
        return tuple(k.replace("_crop", "_embedding") for k in GRAPH_KEYS)
    return GRAPH_KEYS


class CropCNN(nn.Module):
    """(N, C, C, 3) uint8 crops -> (N, out) features: stride-2 convs with GroupNorm and Mish, global average pool."""

    def __init__(self, channels=(16, 32, 64), out: int = 64):
        super().__init__()
        mods, c_in = [], 3
        for c in channels:
            mods += [nn.Conv2d(c_in, c, 3, 2, 1), nn.GroupNorm(max(1, c // 8), c), nn.Mish()]
            c_in = c
        self.net = nn.Sequential(*mods, nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(c_in, out))

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        return self.net(crops.permute(0, 3, 1, 2).float() / 127.5 - 1.0)


class SceneGraphEncoder(nn.Module):
    """obs {sg_*: (B, To, N, ...), lowdim: (B, To, D)} -> (B, To, out_dim). Centroids arrive normalised."""

    def __init__(self, cfg, graph_kwargs: dict, lowdim_keys, shapes):
        super().__init__()
        missing = [k for k in graph_keys(graph_kwargs) if k not in shapes]
        if missing:
            raise KeyError(f"the scene-graph encoder needs {missing}; the observation has {sorted(shapes)}. Build the "
                           "env with SceneGraphObservation(encoder='crop') or train from graph observations")
        drop = tuple(graph_kwargs.get("drop", ()))
        self.use_bbox, self.use_centroid = "bbox" not in drop, "centroid" not in drop
        self.memory = bool(graph_kwargs.get("memory", True))
        self.lowdim_keys = tuple(lowdim_keys)
        self.max_nodes = shapes["sg_node_mask"][0]
        d = cfg.d_model
        self.embedded = "sg_node_embedding" in graph_keys(graph_kwargs)
        if self.embedded:  # frozen features (DINOv2): a learned projection per token
            self.appearance = nn.Sequential(nn.LayerNorm(shapes["sg_node_embedding"][-1]),
                                            nn.Linear(shapes["sg_node_embedding"][-1], d))
        else:
            self.crop_cnn = CropCNN(cfg.crop_channels, d)
        self.frozen_appearance = getattr(cfg, "appearance", "learned") == "frozen"
        if self.frozen_appearance:  # pretrained as a crop autoencoder, then frozen (`encoders.appearance`)
            self.crop_cnn.requires_grad_(False)
        self.entity = nn.Embedding(cfg.max_entities + 1, d)  # 0: the root, 1 + k: entity k
        parts = d
        if self.use_bbox:
            self.bbox_mlp = mlp(4, d, d)
            parts += d
        if self.use_centroid:
            self.centroid_mlp = mlp(3, d, d)
            parts += d
        self.proj = nn.Linear(parts, d)
        self.pos = nn.Parameter(torch.randn(1, self.max_nodes + 1, d) * 0.02)  # index 0 is the root's own
        layer = nn.TransformerEncoderLayer(d, cfg.n_heads, 4 * d, cfg.dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.root_mlp = mlp(d, cfg.hidden, d)
        d_low = flat_dim(shapes, self.lowdim_keys) if self.lowdim_keys else 0
        self.out_dim = cfg.out_dim
        self.head = mlp(d + d_low, cfg.hidden, cfg.out_dim)
        self.max_entities = cfg.max_entities

    def node_mask(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, To, N) bool: the nodes the tokens attend to (present, and visible now without memory)."""
        mask = obs["sg_node_mask"] > 0
        return mask & (obs["sg_node_visible"] > 0) if not self.memory else mask

    def _appearance(self, obs: dict[str, torch.Tensor], mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(BT, N, d) node appearance (zero where masked out) and (BT, d) the root's: from the frozen CNN's cached
        features when the batch holds them (`APPEARANCE_KEYS`), else from the crops or embeddings."""
        b, t, n = obs["sg_node_mask"].shape
        d = self.pos.shape[-1]
        if self.frozen_appearance and APPEARANCE_KEYS[0] in obs:
            node = obs[APPEARANCE_KEYS[0]].flatten(0, 1).float() * mask[..., None]
            return node, obs[APPEARANCE_KEYS[1]].flatten(0, 1).float()
        key = "sg_node_embedding" if self.embedded else "sg_node_crop"
        look = self.appearance if self.embedded else self.crop_cnn
        nodes_in = obs[key].flatten(0, 1)  # (BT, N, C, C, 3) crops or (BT, N, D) embeddings
        root_in = obs["sg_root_embedding" if self.embedded else "sg_root_crop"].flatten(0, 1)
        appearance = nodes_in.new_zeros((b * t, n, d), dtype=self.pos.dtype)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen_appearance):
            if mask.any():
                appearance[mask] = look(nodes_in[mask].float() if self.embedded else nodes_in[mask]).to(
                    appearance.dtype)
            root = look(root_in.float() if self.embedded else root_in)
        return appearance, root

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        b, t, n = obs["sg_node_mask"].shape
        mask = self.node_mask(obs).flatten(0, 1)  # (BT, N)
        d = self.pos.shape[-1]
        appearance, root_look = self._appearance(obs, mask)
        entity = obs["sg_node_entity"].flatten(0, 1).long()
        if int(entity.max()) >= self.max_entities:
            raise ValueError(f"entity index {int(entity.max())} >= max_entities={self.max_entities}: raise "
                             "EncoderConfig.max_entities")
        node_parts = [appearance + self.entity((entity + 1).clamp_min(0))]
        root_parts = [root_look[:, None] + self.entity.weight[0]]
        if self.use_bbox:
            node_parts.append(self.bbox_mlp(obs["sg_node_bbox"].flatten(0, 1).float()))
            root_parts.append(self.bbox_mlp(self.pos.new_tensor(ROOT_BBOX)).expand(b * t, 1, d))
        if self.use_centroid:
            node_parts.append(self.centroid_mlp(obs["sg_node_centroid"].flatten(0, 1).float()))
            root_parts.append(self.centroid_mlp(self.pos.new_zeros(3)).expand(b * t, 1, d))
        nodes = self.proj(torch.cat(node_parts, dim=-1))
        root = self.proj(torch.cat(root_parts, dim=-1))
        tokens = torch.cat([root, nodes], dim=1) + self.pos
        pad = torch.cat([mask.new_zeros(b * t, 1), ~mask], dim=1)  # True = ignored
        out = self.transformer(tokens, src_key_padding_mask=pad)[:, 0]
        feat = [self.root_mlp(out).view(b, t, d)]
        if self.lowdim_keys:
            feat.append(concat_lowdim(obs, self.lowdim_keys))
        return self.head(torch.cat(feat, dim=-1))
