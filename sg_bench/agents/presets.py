"""The methods of the paper as presets of the one agent, at every tier (`make_config(method, tier)`).

A method fixes what the agent observes and how it encodes it (and, for PTP, the transformer head, the long history
and the past actions); a tier (`sg_bench.tiers`) fixes sizes and training. Ablations are ``dataclasses.replace`` of
the scene-graph preset, never copies.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

from sg_bench.agents.config import AgentConfig, DiffusionConfig, EncoderConfig, ObsConfig
from sg_bench.errors import ConfigError
from sg_bench.tiers import TIER_NAMES, get_tier

_SG = ObsConfig(obs_mode="rgbd", scene_graph=True, graph_kwargs=(("drop", ()), ("memory", True)),
                lowdim_keys=("proprio",))

METHODS: dict[str, AgentConfig] = {}
METHODS["oracle_state"] = AgentConfig(method="oracle_state",
                                      obs=ObsConfig(obs_mode="state", lowdim_keys=("proprio", "state")),
                                      encoder=EncoderConfig(kind="lowdim"))
METHODS["rgb"] = AgentConfig(method="rgb", obs=ObsConfig(obs_mode="rgbd", lowdim_keys=("proprio",)),
                             encoder=EncoderConfig(kind="rgb"))
METHODS["scene_graph"] = AgentConfig(method="scene_graph", obs=_SG, encoder=EncoderConfig(kind="scene_graph"))
METHODS["sg_no_3d"] = replace(METHODS["scene_graph"], method="sg_no_3d",
                              obs=replace(_SG, graph_kwargs=(("drop", ("centroid",)), ("memory", True))))
METHODS["sg_no_location"] = replace(METHODS["scene_graph"], method="sg_no_location",
                                    obs=replace(_SG, graph_kwargs=(("drop", ("centroid", "bbox")), ("memory", True))))
METHODS["visible_objects"] = replace(METHODS["scene_graph"], method="visible_objects",
                                     obs=replace(_SG, graph_kwargs=(("drop", ()), ("memory", False))))
# PTP over the cameras: a frozen short-context image encoder (an `rgb` checkpoint's), 10 frames of history,
# 10 past actions in the window, 10 candidates at test.
METHODS["ptp"] = replace(METHODS["rgb"], method="ptp",
                         diffusion=DiffusionConfig(backbone="transformer", n_obs_steps=10, n_past_actions=10,
                                                   n_candidates=10))

def _tier(cfg: AgentConfig, tier_name: str) -> AgentConfig:
    """`cfg` with the sizes and training of tier `tier_name` (`sg_bench.tiers`, the only source of those numbers)."""
    tier = get_tier(tier_name)
    d, e, t = cfg.diffusion, cfg.encoder, cfg.train
    ptp, lowdim = d.backbone == "transformer", e.kind == "lowdim"
    d = replace(d, **dict(tier.diffusion), **(dict(tier.ptp_diffusion) if ptp else {}))
    prediction = tier.prediction_type_lowdim if lowdim else tier.prediction_type
    if prediction is not None:
        d = replace(d, prediction_type=prediction)
    e = replace(e, **dict(tier.encoder))
    if e.kind == "rgb" and tier.rgb_resnet_width is not None:
        e = replace(e, resnet_width=tier.rgb_resnet_width)
    camera = e.kind == "rgb" and not ptp
    if camera:
        e = replace(e, **dict(tier.rgb_encoder))
    if e.kind == "scene_graph" and tier.graph_appearance is not None:
        e = replace(e, appearance=tier.graph_appearance)
    if tier_name == "smoke" and ptp:  # no rgb run to freeze in seconds: PTP's encoder starts from its init
        e = replace(e, frozen_from="init")
    steps = tier.steps_for(lowdim)
    t = replace(t, **(dict(tier.train) | (dict(tier.rgb_train) if camera else {})
                      | {"steps": steps, "eval_every": tier.eval_every_for(lowdim, steps)}))
    return replace(cfg, tier=tier_name, diffusion=d, encoder=e, train=t)


def with_dinov2(cfg: AgentConfig, checkpoint: str) -> AgentConfig:
    """A graph method's config with frozen DINOv2 node features from the local ``transformers`` checkpoint folder
    `checkpoint` (computed once per dataset by the offline graph pass and cached) instead of learned crop CNNs."""
    if not cfg.obs.scene_graph:
        raise ConfigError(f"{cfg.method} reads no scene graph: DINOv2 node features apply to the graph methods only")
    kwargs = dict(cfg.obs.graph_kwargs) | {"encoder": f"dinov2:{checkpoint}"}
    # DINOv2's features are frozen already: no crop CNN to pretrain (a tier's frozen crop appearance gives way)
    return replace(cfg, obs=replace(cfg.obs, graph_kwargs=tuple(sorted(kwargs.items()))),
                   encoder=replace(cfg.encoder, appearance="learned"))


@cache
def proprio_part_names(env_id: str) -> tuple[str, ...]:
    """The names of `env_id`'s proprioception parts (`sg_bench.envs.proprio_parts`), read once per process."""
    from sg_bench.envs import proprio_parts

    return tuple(name for name, _ in proprio_parts(env_id) or ())


def with_task(cfg: AgentConfig, env_id: str) -> AgentConfig:
    """`cfg` with its tier's rules for the task `env_id`: the proprioception parts a camera or graph method does
    not read there (`Tier.hidden_proprio`, those of them the task's robot has), and the frame of the
    privileged-state method's object poses on a mobile-base task (`Tier.mobile_state_frame`), and the frame and
    symlog of a graph method's centroids there (`Tier.mobile_centroid_frame`, `mobile_centroid_symlog`). The tiers
    without such rules and the tasks they do not touch keep `cfg` as it is."""
    from sg_bench.envs import SPOT_IDS

    tier = get_tier(cfg.tier)
    if cfg.encoder.kind == "lowdim":
        frame = tier.mobile_state_frame
        if frame == "world" or "state" not in cfg.obs.lowdim_keys or env_id not in SPOT_IDS:
            return cfg
        return replace(cfg, obs=replace(cfg.obs, state_frame=frame))
    hidden = tier.hidden_proprio
    if hidden and "proprio" in cfg.obs.lowdim_keys:
        parts = proprio_part_names(env_id)
        drop = tuple(p for p in hidden if p in parts)
        if drop:
            cfg = replace(cfg, obs=replace(cfg.obs, proprio_drop=drop))
    located = cfg.obs.scene_graph and "centroid" not in cfg.obs.graph.get("drop", ())
    if located and env_id in SPOT_IDS:
        cfg = replace(cfg, obs=replace(cfg.obs, centroid_frame=tier.mobile_centroid_frame,
                                       centroid_symlog=tier.mobile_centroid_symlog))
    return cfg


def make_config(method: str, tier: str = "quick", **train_overrides) -> AgentConfig:
    """The resolved config of `method` at `tier`; `train_overrides` replace `TrainConfig` fields (steps, seed...)."""
    if method not in METHODS:
        raise ConfigError(f"method={method!r}: use one of {sorted(METHODS)}")
    cfg = _tier(METHODS[method], tier)
    if "steps" in train_overrides:
        steps = train_overrides["steps"]
        train_overrides.setdefault("warmup_steps", min(cfg.train.warmup_steps, steps))
        train_overrides.setdefault("eval_every", get_tier(tier).eval_every_for(cfg.encoder.kind == "lowdim", steps))
    if train_overrides:
        cfg = replace(cfg, train=replace(cfg.train, **train_overrides))
    return cfg


PRESETS = {tier: {m: make_config(m, tier) for m in METHODS} for tier in TIER_NAMES}
"""Every method's resolved config at every tier."""
