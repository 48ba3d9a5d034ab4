"""Frozen configs of the one diffusion agent: what it observes, how it encodes it, the diffusion and the training.

Every field is validated in ``__post_init__`` with a message that says what to change. Presets
(`sg_bench.agents.presets`) build these with ``dataclasses.replace``; the resolved config goes into every
checkpoint (`config_to_dict`) and is rebuilt from it (`config_from_dict`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from sg_bench.errors import ConfigError

ENCODERS = ("lowdim", "rgb", "scene_graph")
BACKBONES = ("unet", "transformer")
HEADS = ("diffusion", "chunk")
PREDICTION_TYPES = ("epsilon", "sample")
OBS_MODES = ("rgbd", "state")
STATE_FRAMES = ("world", "body")
GRAPH_ABLATION_KEYS = ("centroid", "bbox")


RGB_POOLS = ("avg", "spatial_softmax")
APPEARANCES = ("learned", "frozen")


def _added(default) -> Any:
    """A field added after results were recorded under the configs' hashes: `config_to_dict` leaves it out while it
    holds its default, so every older run keeps its key (a run folder, a recipe hash) and reads back unchanged."""
    return field(default=default, metadata={"added": True})


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass(frozen=True)
class ObsConfig:
    """Which observation the agent needs and how its env stack is built for evaluation."""

    obs_mode: str = "rgbd"
    """The env's ``obs_mode``: ``"rgbd"`` (cameras) or ``"state"`` (privileged low-dim state, no rendering)."""
    scene_graph: bool = False
    """Wrap the env in `SceneGraphObservation` with `graph_kwargs`."""
    graph_kwargs: tuple[tuple[str, Any], ...] = ()
    """`SceneGraphObservation` kwargs as sorted (name, value) pairs, e.g. ``(("memory", False),)``."""
    lowdim_keys: tuple[str, ...] = ("proprio",)
    """Low-dimensional observation keys fed to the encoder (normalised per dimension to [-1, 1])."""
    image_keys: tuple[str, ...] = ()
    """Camera keys fed to the image encoder (``wrist_rgb``...); empty means every ``*_rgb`` camera of the task."""
    proprio_drop: tuple[str, ...] = _added(())
    """Parts of ``proprio`` the agent does not see, by the env's names (`MujocoTaskEnv.proprio_parts`, e.g. Spot's
    ``("base_velocity", "legs")``): they normalise to 0 in training and at test, so the agent keeps its input
    size and cannot read them."""
    state_frame: str = _added("world")
    """The frame of the privileged ``state``'s object poses: ``"world"``, or ``"body"``, the mobile robot's base
    frame (the Spot envs' ``state_frame``): the training data's state is rebuilt by replaying each demo in an env
    built with it, and the evaluation env is built with it, so one env's code gives both. The same information,
    an object's offset from the robot read directly instead of through the base pose."""
    state_symlog: float = _added(0.0)
    """0: the privileged ``state`` is min-max normalised as it is. A scale ``s`` > 0 (in the state's units, metres
    for positions): each of its dimensions passes through ``sign(x) * ln(1 + |x| / s)`` first, so that a 1 cm
    offset near the robot keeps its resolution beside a range of tens of metres (HeatUpTeaLong's 24-28 m walk in
    the base frame). Monotone per dimension: the same information, resolved where it is small."""
    centroid_frame: str = _added("world")
    """The frame of the graph nodes' centroids as the agent reads them: ``"world"`` (the wrapper's, the paper's:
    anchored by odometry), or ``"body"``: each centroid re-expressed in the robot base's frame from the odometry
    pose in ``proprio`` (its ``base_pose`` part; the Spot tasks), in training and at test alike. The same
    information: a remembered node's world centroid, seen from where the robot stands now."""
    centroid_symlog: float = _added(0.0)
    """``state_symlog`` for the graph nodes' centroids (0: linear)."""

    def __post_init__(self):
        _check(self.obs_mode in OBS_MODES, f"obs_mode={self.obs_mode!r}: use one of {OBS_MODES}")
        _check(not (self.scene_graph and self.obs_mode != "rgbd"),
               "the scene-graph wrapper reads cameras: set obs_mode='rgbd' with scene_graph=True")
        names = [k for k, _ in self.graph_kwargs]
        _check(names == sorted(set(names)), f"graph_kwargs {names} must be unique and sorted by name")
        _check(not (self.graph_kwargs and not self.scene_graph), "graph_kwargs given but scene_graph=False")
        _check(len(self.lowdim_keys) > 0 or self.scene_graph or self.obs_mode == "rgbd",
               "the agent needs at least one observation key")
        _check(len(set(self.proprio_drop)) == len(self.proprio_drop),
               f"proprio_drop {list(self.proprio_drop)} names a part twice")
        _check(not self.proprio_drop or "proprio" in self.lowdim_keys,
               f"proprio_drop {list(self.proprio_drop)} but 'proprio' is not in lowdim_keys {list(self.lowdim_keys)}")
        _check(self.state_frame in STATE_FRAMES, f"state_frame={self.state_frame!r}: use one of {STATE_FRAMES}")
        _check(self.state_frame == "world" or "state" in self.lowdim_keys,
               f"state_frame={self.state_frame!r} turns the privileged state, but 'state' is not in lowdim_keys "
               f"{list(self.lowdim_keys)}")
        for name in ("state_symlog", "centroid_symlog"):
            value = getattr(self, name)
            _check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                   and value >= 0, f"{name}={value!r}: give 0 (linear) or a positive scale in the data's units")
        _check(self.state_symlog == 0 or "state" in self.lowdim_keys,
               f"state_symlog={self.state_symlog} scales the privileged state, but 'state' is not in lowdim_keys "
               f"{list(self.lowdim_keys)}")
        _check(self.centroid_frame in STATE_FRAMES,
               f"centroid_frame={self.centroid_frame!r}: use one of {STATE_FRAMES}")
        located = self.scene_graph and "centroid" not in dict(self.graph_kwargs).get("drop", ())
        _check((self.centroid_frame == "world" and self.centroid_symlog == 0) or located,
               f"centroid_frame={self.centroid_frame!r}, centroid_symlog={self.centroid_symlog}: the agent reads no "
               "graph centroids (scene_graph=False or drop holds 'centroid'); leave them at 'world' and 0")
        odometry = "proprio" in self.lowdim_keys and "base_pose" not in self.proprio_drop
        _check(self.centroid_frame == "world" or odometry,
               "centroid_frame='body' reads the base's odometry pose from 'proprio': keep 'proprio' in lowdim_keys "
               f"{list(self.lowdim_keys)} and 'base_pose' out of proprio_drop {list(self.proprio_drop)}")

    @property
    def graph(self) -> dict[str, Any]:
        return dict(self.graph_kwargs)


@dataclass(frozen=True)
class EncoderConfig:
    """The observation encoder: its kind and widths."""

    kind: str = "lowdim"
    """``"lowdim"`` (an MLP over the low-dim keys), ``"rgb"`` (ResNet-18 with GroupNorm per camera, plus the
    low-dim keys) or ``"scene_graph"`` (node tokens through a transformer encoder, plus the low-dim keys)."""
    hidden: int = 256
    """Width of the MLPs (lowdim trunk; graph bbox/centroid MLPs use ``d_model``)."""
    out_dim: int = 128
    """Feature size per observation step (the conditioning vector is ``n_obs_steps * out_dim``)."""
    # rgb
    crop_fraction: float = 0.9
    """Random crop side as a fraction of the image in training; the same-size centre crop at test."""
    resnet_width: int = 64
    """Base width of the ResNet-18 (64: torchvision's own; the quick tier's 16 scales every stage by 1/4)."""
    pool: str = _added("avg")
    """How the ResNet's last feature map becomes a vector: ``"avg"`` (global average pool, torchvision's) or
    ``"spatial_softmax"`` (Diffusion Policy's and robomimic's: `keypoints` learned soft-argmax image positions)."""
    stages: int = _added(4)
    """ResNet stages kept (4: all of ResNet-18; 3 ends at stride 16, a 4x4 map from a 58-pixel crop where all four
    leave 2x2, too coarse for keypoints)."""
    keypoints: int = _added(32)
    """Keypoints of the spatial softmax (each gives an expected x and y)."""
    channels_last: bool = _added(False)
    """The ResNet's weights and images in channels-last memory format, the layout oneDNN's CPU convolutions run
    fastest in: the same network and function, a cheaper step (``leaderboard/diagnostics/train_step``)."""
    # scene graph
    d_model: int = 64
    """Token width of the graph transformer."""
    n_layers: int = 2
    """Transformer encoder layers."""
    n_heads: int = 4
    """Attention heads."""
    crop_channels: tuple[int, ...] = (16, 32, 64)
    """Channels of the small CNN over node crops (stride 2 each)."""
    max_entities: int = 16
    """Size of the entity-index embedding table (indices into the task's entity list)."""
    dropout: float = 0.0
    """Dropout in the graph transformer."""
    appearance: str = _added("learned")
    """Where the graph's node appearance ``e_i`` comes from: ``"learned"`` (the crop CNN trained end to end with the
    policy) or ``"frozen"`` (the crop CNN pretrained once per run as a crop autoencoder on the demos' own crops,
    then frozen and its features cached: a cheaper training step, `sg_bench.agents.encoders.appearance`)."""
    appearance_steps: int = _added(2000)
    """Pretraining steps (batch 128) of the frozen appearance's crop autoencoder."""
    frozen_from: str = ""
    """PTP's frozen short-context encoder: a checkpoint path whose encoder is loaded and frozen, ``"init"`` to
    freeze the encoder as initialised (tests only), or ``""`` to train the encoder end to end."""

    def __post_init__(self):
        _check(self.kind in ENCODERS, f"encoder kind={self.kind!r}: use one of {ENCODERS}")
        _check(self.hidden > 0 and self.out_dim > 0, "hidden and out_dim must be positive")
        _check(0.5 <= self.crop_fraction <= 1.0, f"crop_fraction={self.crop_fraction} must be in [0.5, 1]")
        _check(self.resnet_width >= 16 and self.resnet_width % 16 == 0,
               f"resnet_width={self.resnet_width} must be a multiple of 16 (GroupNorm of 16 channels a group)")
        _check(self.pool in RGB_POOLS, f"pool={self.pool!r}: use one of {RGB_POOLS}")
        _check(1 <= self.stages <= 4, f"stages={self.stages} must be in 1..4 (ResNet-18 has four)")
        _check(self.keypoints >= 1, f"keypoints={self.keypoints} must be >= 1")
        _check(self.d_model % self.n_heads == 0, f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        _check(self.n_layers >= 1 and len(self.crop_channels) >= 1, "need n_layers >= 1 and crop channels")
        _check(0.0 <= self.dropout < 1.0, f"dropout={self.dropout} must be in [0, 1)")
        _check(self.appearance in APPEARANCES, f"appearance={self.appearance!r}: use one of {APPEARANCES}")
        _check(self.appearance_steps >= 1, f"appearance_steps={self.appearance_steps} must be >= 1")


@dataclass(frozen=True)
class DiffusionConfig:
    """Diffusion over action chunks: horizons, noise schedule, the denoiser backbone."""

    n_obs_steps: int = 2
    """To: observation steps the policy conditions on."""
    horizon: int = 16
    """H: actions predicted per chunk."""
    n_action_steps: int = 8
    """Ta: actions of each chunk executed before predicting again."""
    num_train_timesteps: int = 100
    """DDPM training steps (squaredcos_cap_v2)."""
    num_inference_steps: int = 10
    """DDIM sampling steps (from the DDPM config; no retraining)."""
    prediction_type: str = "epsilon"
    """What the denoiser predicts: ``"epsilon"`` (the noise, Diffusion Policy) or ``"sample"`` (the clean chunk)."""
    clip_sample: bool = True
    """Clip the predicted clean chunk to [-1, 1] while sampling."""
    backbone: str = "unet"
    """``"unet"`` (1-D conditional U-Net with FiLM) or ``"transformer"`` (PTP's head)."""
    down_dims: tuple[int, ...] = (256, 512, 1024)
    """U-Net channels per level."""
    kernel_size: int = 5
    """U-Net temporal kernel."""
    n_groups: int = 8
    """GroupNorm groups in the U-Net."""
    step_embed_dim: int = 128
    """Sinusoidal diffusion-step embedding size."""
    # transformer head (PTP)
    t_layers: int = 4
    """Transformer head layers."""
    t_width: int = 256
    """Transformer head width."""
    t_heads: int = 4
    """Transformer head attention heads."""
    # PTP
    n_past_actions: int = 0
    """PTP: past actions in the action window (loss on them too); 0 for every other method."""
    n_candidates: int = 1
    """PTP: samples per chunk at test; the one whose predicted past best matches the executed past is run."""
    # the action head
    head: str = _added("diffusion")
    """``"diffusion"`` (DDPM training, DDIM sampling) or ``"chunk"``: ACT's deterministic chunk head, the same
    backbone regressing the normalised action window in one pass (L1 loss), no noise and no sampling steps."""
    ensemble_decay: float = _added(-1.0)
    """``head="chunk"`` only: ACT's temporal ensembling; >= 0 predicts a window every step and executes the
    average of every window's prediction for this step, weighted ``exp(-ensemble_decay * i)`` (i = 0: the
    oldest prediction); < 0 (the default) executes ``n_action_steps`` of each window as the diffusion head does."""

    def __post_init__(self):
        _check(1 <= self.n_obs_steps <= self.horizon, f"n_obs_steps={self.n_obs_steps} must be in [1, horizon]")
        future = self.horizon if self.n_past_actions else self.horizon - self.n_obs_steps + 1
        _check(1 <= self.n_action_steps <= future,
               f"n_action_steps={self.n_action_steps} must be in [1, {future}]: the executed actions start at the "
               f"current step, index {self.exec_offset} of the {self.window}-step action window")
        _check(self.prediction_type in PREDICTION_TYPES,
               f"prediction_type={self.prediction_type!r}: use one of {PREDICTION_TYPES}")
        _check(self.backbone in BACKBONES, f"backbone={self.backbone!r}: use one of {BACKBONES}")
        _check(1 <= self.num_inference_steps <= self.num_train_timesteps,
               f"num_inference_steps={self.num_inference_steps} must be in [1, num_train_timesteps]")
        _check(all(d % self.n_groups == 0 for d in self.down_dims),
               f"every down_dims entry {self.down_dims} must be divisible by n_groups={self.n_groups}")
        _check(self.backbone == "transformer" or self.horizon % (2 ** (len(self.down_dims) - 1)) == 0,
               f"horizon={self.horizon} must be divisible by 2**(len(down_dims)-1) for the U-Net")
        _check(self.t_width % self.t_heads == 0, "t_width must be divisible by t_heads")
        ptp = self.n_past_actions > 0 or self.n_candidates > 1
        _check(not ptp or self.backbone == "transformer", "PTP settings need backbone='transformer'")
        _check(self.n_candidates >= 1 and self.n_past_actions >= 0, "need n_candidates >= 1, n_past_actions >= 0")
        _check(self.head in HEADS, f"head={self.head!r}: use one of {HEADS}")
        _check(self.head == "chunk" or self.ensemble_decay < 0,
               f"ensemble_decay={self.ensemble_decay} needs head='chunk' (temporal ensembling averages deterministic "
               "chunks); set it below 0 for the diffusion head")
        _check(self.head == "diffusion" or self.n_candidates == 1,
               "the chunk head is deterministic: its candidates would all be the same; use n_candidates=1")
        _check(self.n_candidates == 1 or self.n_past_actions > 0,
               "selecting among n_candidates samples needs predicted past actions (n_past_actions > 0)")

    @property
    def window(self) -> int:
        """W: actions the denoiser sees. Diffusion Policy: H steps from the oldest observation step; PTP: the
        ``n_past_actions`` executed before the current step, then H from it."""
        return self.n_past_actions + self.horizon if self.n_past_actions else self.horizon

    @property
    def exec_offset(self) -> int:
        """Index in the action window of the current step's action (what runs first)."""
        return self.n_past_actions if self.n_past_actions else self.n_obs_steps - 1


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, EMA and bookkeeping."""

    steps: int = 10_000
    """Gradient steps in total (a resumed run trains up to this many)."""
    batch_size: int = 64
    """Windows per step."""
    lr: float = 1e-4
    """AdamW peak learning rate."""
    betas: tuple[float, float] = (0.95, 0.999)
    """AdamW betas."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    warmup_steps: int = 500
    """Linear warm-up of the cosine schedule."""
    ema_power: float = 0.75
    """EMA warm-up power (Diffusion Policy: 0.75)."""
    ema_max_decay: float = 0.9999
    """EMA decay ceiling."""
    val_episodes: int = 5
    """Held-out episodes (the last by name) for the validation loss."""
    val_every: int = 500
    """Steps between validation losses."""
    log_every: int = 50
    """Steps between loss rows in the CSV."""
    checkpoint_every: int = 1000
    """Steps between resumable checkpoints (``last.pt``) and EMA snapshots (``snapshots/step_*.pt``)."""
    eval_every: int = 0
    """Steps between in-training evaluations of the EMA weights (``evals.csv``: success against minutes); 0: none."""
    eval_episodes: int = 20
    """Episodes per in-training evaluation (validation seeds ``VALIDATION_SEED + k``: disjoint from the demos' seeds
    and from the leaderboard's evaluation seeds ``EVAL_SEED + k``)."""
    bf16: bool = False
    """bf16 autocast on the CPU over the training forward (encoder and action head); the loss, the optimiser and
    evaluation stay in float32."""
    seed: int = 0
    """Seed of batches, noise, augmentation and initialisation."""

    def __post_init__(self):
        _check(self.steps >= 1 and self.batch_size >= 1, "steps and batch_size must be >= 1")
        _check(self.lr > 0 and self.weight_decay >= 0, "lr must be > 0 and weight_decay >= 0")
        _check(0 <= self.warmup_steps <= self.steps, f"warmup_steps={self.warmup_steps} must be in [0, steps]")
        _check(0 < self.ema_power <= 1 and 0 < self.ema_max_decay < 1, "ema_power in (0, 1], ema_max_decay in (0, 1)")
        _check(self.val_episodes >= 0, "val_episodes must be >= 0")
        _check(min(self.val_every, self.log_every, self.checkpoint_every) >= 1, "intervals must be >= 1")
        _check(self.eval_every >= 0 and self.eval_episodes >= 1, "eval_every must be >= 0 and eval_episodes >= 1")


@dataclass(frozen=True)
class AgentConfig:
    """One method at one tier: observation, encoder, diffusion and training."""

    method: str = "oracle_state"
    """Preset name (see `sg_bench.agents.presets.METHODS`)."""
    tier: str = "quick"
    """Tier name (smoke / quick / paper)."""
    obs: ObsConfig = field(default_factory=ObsConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self):
        if self.encoder.kind == "scene_graph":
            _check(self.obs.scene_graph, "the scene_graph encoder needs obs.scene_graph=True")
        if self.encoder.appearance == "frozen":
            _check(self.encoder.kind == "scene_graph" and self.obs.graph.get("encoder", "crop") == "crop",
                   "encoder.appearance='frozen' pretrains the graph's crop CNN: it needs the scene_graph encoder "
                   "over crops (no graph encoder='dinov2:...', whose features are frozen already)")
        if self.encoder.kind == "lowdim":
            _check(bool(self.obs.lowdim_keys), "the lowdim encoder needs obs.lowdim_keys")
        if self.obs.obs_mode == "state":
            _check(self.encoder.kind == "lowdim", "obs_mode='state' renders nothing: use the lowdim encoder")


def config_to_dict(cfg: AgentConfig) -> dict[str, Any]:
    """A JSON-able dict of the resolved config (tuples become lists), without the fields added after results were
    recorded (`_added`) while they hold their defaults: hashes of older configs stay what they were."""
    out = dataclasses.asdict(cfg)
    for name in ("obs", "encoder", "diffusion", "train"):
        section = getattr(cfg, name)
        for f in dataclasses.fields(section):
            if f.metadata.get("added") and getattr(section, f.name) == f.default:
                del out[name][f.name]
    return out


def _tuplify(value):
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def override_config(cfg: AgentConfig, items: list[str] | tuple[str, ...]) -> AgentConfig:
    """`cfg` with ``section.field=value`` overrides applied (``--set diffusion.prediction_type=sample``).

    Values parse as JSON where they can (``3e-4``, ``[64,128,256]``, ``true``), else as strings; lists become
    tuples. An unknown section or field, or a value the config refuses, is a `ConfigError` saying what to change.
    """
    parts = {"obs": ObsConfig, "encoder": EncoderConfig, "diffusion": DiffusionConfig, "train": TrainConfig}
    changes: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot:
            raise ConfigError(f"--set expects section.field=value (e.g. diffusion.prediction_type=sample), "
                              f"got {item!r}")
        if section not in parts:
            raise ConfigError(f"--set {item!r}: unknown section {section!r}; use one of {sorted(parts)}")
        known = {f.name for f in dataclasses.fields(parts[section])}
        if name not in known:
            raise ConfigError(f"--set {item!r}: {section} has no field {name!r}; known: {sorted(known)}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        changes.setdefault(section, {})[name] = _tuplify(value)
    try:
        return dataclasses.replace(cfg, **{s: dataclasses.replace(getattr(cfg, s), **c) for s, c in changes.items()})
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"--set {' '.join(items)}: {exc}") from exc


def config_from_dict(d: dict[str, Any]) -> AgentConfig:
    """Inverse of `config_to_dict`; an unknown field is an error naming it."""
    parts = {"obs": ObsConfig, "encoder": EncoderConfig, "diffusion": DiffusionConfig, "train": TrainConfig}
    kwargs = {}
    for key, value in d.items():
        if key in parts:
            cls = parts[key]
            known = {f.name for f in dataclasses.fields(cls)}
            unknown = set(value) - known
            if unknown:
                raise ConfigError(f"config section {key!r} has unknown fields {sorted(unknown)}; "
                                  f"known: {sorted(known)}")
            kwargs[key] = cls(**{k: _tuplify(v) for k, v in value.items()})
        elif key in ("method", "tier"):
            kwargs[key] = value
        else:
            raise ConfigError(f"unknown config field {key!r}")
    return AgentConfig(**kwargs)
