"""Observation encoders: normalised observations (B, To, ...) -> per-step features (B, To, out_dim)."""

from sg_bench.agents.encoders.lowdim import LowDimEncoder
from sg_bench.agents.encoders.rgb import RgbEncoder
from sg_bench.agents.encoders.scene_graph import SceneGraphEncoder

__all__ = ["LowDimEncoder", "RgbEncoder", "SceneGraphEncoder", "build_encoder"]


def build_encoder(cfg, shapes: dict[str, tuple[int, ...]]):
    """The encoder an `AgentConfig` names, for observation arrays of `shapes` (per step, no batch/time axes)."""
    kind = cfg.encoder.kind
    if kind == "lowdim":
        return LowDimEncoder(cfg.encoder, cfg.obs.lowdim_keys, shapes)
    if kind == "rgb":
        return RgbEncoder(cfg.encoder, image_keys(cfg, shapes), cfg.obs.lowdim_keys, shapes)
    return SceneGraphEncoder(cfg.encoder, cfg.obs.graph, cfg.obs.lowdim_keys, shapes)


def image_keys(cfg, shapes) -> tuple[str, ...]:
    """The camera keys the rgb encoder reads: the config's, or every ``*_rgb`` key of the data."""
    keys = cfg.obs.image_keys or tuple(sorted(k for k in shapes if k.endswith("_rgb")))
    if not keys:
        raise ValueError(f"the rgb encoder found no camera: observation keys are {sorted(shapes)}")
    return keys
