"""The methods of the paper as presets of the one agent, at three tiers (`make_config(method, tier)`).

A method fixes what the agent observes and how it encodes it (and, for PTP, the transformer head, the long history
and the past actions); a tier fixes sizes and training. Ablations are ``dataclasses.replace`` of the scene-graph
preset, never copies. Tiers:

- ``smoke``: tiny nets and tens of steps, for tests and CI.
- ``quick``: one method on one task within about an hour of one CPU core, train and evaluate (sized by the gate
  of issue 13; see the README's "Agents" section for what it measures and how it differs from the paper).
- ``paper``: the paper's sizes (U-Net [256, 512, 1024], DDIM 16, 200 epochs of the demos, batch 64), GPU work.
"""

from __future__ import annotations

from dataclasses import replace

from sg_bench.agents.config import AgentConfig, DiffusionConfig, EncoderConfig, ObsConfig
from sg_bench.errors import ConfigError

_SG = ObsConfig(obs_mode="rgbd", scene_graph=True, graph_kwargs=(("drop", ()), ("memory", True)), lowdim_keys=("proprio",))

METHODS: dict[str, AgentConfig] = {}
METHODS["oracle_state"] = AgentConfig(method="oracle_state", obs=ObsConfig(obs_mode="state", lowdim_keys=("proprio", "state")),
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

TIER_NAMES = ("smoke", "quick", "paper")


def _tier(cfg: AgentConfig, tier: str) -> AgentConfig:
    d, e, t = cfg.diffusion, cfg.encoder, cfg.train
    ptp = d.backbone == "transformer"
    if tier == "smoke":
        d = replace(d, down_dims=(16, 32), n_groups=4, step_embed_dim=16, num_inference_steps=4, horizon=8,
                    n_action_steps=4, t_width=32, t_layers=1, t_heads=2,
                    **({"n_obs_steps": 3, "n_past_actions": 3, "n_candidates": 3} if ptp else {}))
        e = replace(e, hidden=32, out_dim=16, d_model=16, n_heads=2, n_layers=1, crop_channels=(8, 16),
                    resnet_width=16 if e.kind == "rgb" else e.resnet_width, frozen_from="init" if ptp else "")
        t = replace(t, steps=20, batch_size=8, lr=1e-3, warmup_steps=2, val_episodes=1, val_every=10, log_every=5,
                    checkpoint_every=10)
    elif tier == "quick":
        # Measured on PineappleBowl (README, "Quick tier"): the state policy learns far faster predicting the clean
        # chunk (sample: 94 % of 50 after 8k steps; epsilon: 62 % after 12k), the camera and graph policies do not
        # (scene_graph, sample: 48 % after 8k; epsilon: 70 % after 12k), so each keeps what worked for it.
        lowdim = e.kind == "lowdim"
        d = replace(d, down_dims=(32, 64, 128), n_groups=8, step_embed_dim=64, num_inference_steps=10,
                    prediction_type="sample" if lowdim else "epsilon", t_width=128, t_layers=3)
        e = replace(e, hidden=256, out_dim=64, d_model=64, n_heads=4, n_layers=2, crop_channels=(16, 32, 64),
                    resnet_width=16 if e.kind == "rgb" else e.resnet_width)
        t = replace(t, steps=8_000 if lowdim else 12_000, batch_size=64, lr=1e-3, warmup_steps=200, val_episodes=8,
                    val_every=500,
                    log_every=50, checkpoint_every=1000, eval_every=2000, eval_episodes=20)
    elif tier == "paper":
        d = replace(d, down_dims=(256, 512, 1024), num_inference_steps=16, step_embed_dim=128)
        e = replace(e, hidden=512, out_dim=256, d_model=256, n_heads=8, n_layers=4)
        t = replace(t, steps=200 * 300 * 110 // 64, batch_size=64, lr=1e-4, warmup_steps=500, val_episodes=10,
                    val_every=2000, checkpoint_every=5000)
    else:
        raise ValueError(f"tier={tier!r}: use one of {TIER_NAMES}")
    return replace(cfg, tier=tier, diffusion=d, encoder=e, train=t)


def with_dinov2(cfg: AgentConfig, checkpoint: str) -> AgentConfig:
    """A graph method's config with frozen DINOv2 node features from the local ``transformers`` checkpoint folder
    `checkpoint` (computed once per dataset by the offline graph pass and cached) instead of learned crop CNNs."""
    if not cfg.obs.scene_graph:
        raise ConfigError(f"{cfg.method} reads no scene graph: DINOv2 node features apply to the graph methods only")
    kwargs = dict(cfg.obs.graph_kwargs) | {"encoder": f"dinov2:{checkpoint}"}
    return replace(cfg, obs=replace(cfg.obs, graph_kwargs=tuple(sorted(kwargs.items()))))


def make_config(method: str, tier: str = "quick", **train_overrides) -> AgentConfig:
    """The resolved config of `method` at `tier`; `train_overrides` replace `TrainConfig` fields (steps, seed...)."""
    if method not in METHODS:
        raise ValueError(f"method={method!r}: use one of {sorted(METHODS)}")
    cfg = _tier(METHODS[method], tier)
    if "steps" in train_overrides and "warmup_steps" not in train_overrides:
        train_overrides["warmup_steps"] = min(cfg.train.warmup_steps, train_overrides["steps"])
    if train_overrides:
        cfg = replace(cfg, train=replace(cfg.train, **train_overrides))
    return cfg


TIERS = {tier: {m: make_config(m, tier) for m in METHODS} for tier in TIER_NAMES}
