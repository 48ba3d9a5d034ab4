"""The tiers of the benchmark: the one owner of every number a tier fixes.

A tier says how big an experiment is: how many demos are collected per scenario and at what camera size, how
many episodes evaluate a cell, how long training runs and how big the agent is. The method presets
(`sg_bench.agents.presets`) apply a tier's agent sizes to every method; the sweep (`sg_bench.bench`) reads the
demos, image size and evaluation episodes from here. Adding a tier is one `Tier` in `TIERS`.

- ``smoke``: tiny nets and tens of steps, for tests and CI (seconds).
- ``quick``: one method on one task within about an hour of one CPU core on a short task and three on a long one
  (the training length follows the store, capped), train and evaluate: the committed leaderboard.
- ``paper``: the paper's sizes (U-Net [256, 512, 1024], DDIM 16, 200 epochs of the demos, batch 64): GPU work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sg_bench.errors import ConfigError

Overrides = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Budget:
    """How long a method trains at a tier: a fixed number of steps, or passes over the store's training windows
    (``epochs``), at least `steps` and at most `max_steps`."""

    steps: int
    """The training steps when `epochs` is None; with `epochs`, the fewest."""
    epochs: float | None = None
    """Passes over the training windows (one window per demo step): steps = ceil(epochs x windows / batch)."""
    max_steps: int | None = None
    """The most steps `epochs` may ask for (a CPU cap); None: no cap."""
    evals: int | None = None
    """In-training evaluations spread evenly over the schedule (every ceil(steps / evals) steps, whatever the
    store resolves the steps to); None: the tier's ``eval_every``."""

    def __post_init__(self):
        if self.steps < 1:
            raise ConfigError(f"Budget(steps={self.steps}): give at least 1 step")
        if self.epochs is not None and self.epochs <= 0:
            raise ConfigError(f"Budget(epochs={self.epochs}): give a positive number of passes, or None")
        if self.max_steps is not None and self.max_steps < self.steps:
            raise ConfigError(f"Budget(max_steps={self.max_steps}) is below steps={self.steps}")
        if self.evals is not None and not 1 <= self.evals <= self.steps:
            raise ConfigError(f"Budget(evals={self.evals}): give between 1 and steps={self.steps} evaluations, "
                              "or None")

    def resolve(self, train_windows: int | None, batch_size: int) -> int:
        """The training steps for a store of `train_windows` training windows (None: not known yet, `steps`)."""
        if self.epochs is None or train_windows is None:
            return self.steps
        if train_windows < 1 or batch_size < 1:
            raise ConfigError(f"train_windows={train_windows}, batch_size={batch_size}: both must be >= 1")
        steps = max(self.steps, math.ceil(self.epochs * train_windows / batch_size))
        return steps if self.max_steps is None else min(steps, self.max_steps)

    def eval_every(self, steps: int, default: int) -> int:
        """The in-training evaluation period of a `steps`-step schedule (`default`: the tier's, without `evals`)."""
        return default if self.evals is None else math.ceil(steps / self.evals)


@dataclass(frozen=True)
class Tier:
    name: str
    demos: int | None
    """Successful demos collected per task and scenario (None: the paper's count for the task)."""
    image_size: int
    """Camera size (pixels) the demos are rendered at and the agents see."""
    eval_episodes: int
    """Evaluation episodes per leaderboard cell."""
    budget: Budget
    """How long the camera and graph methods train (batch ``train["batch_size"]``)."""
    budget_lowdim: Budget
    """How long the privileged-state method (a cheaper learner) trains."""
    diffusion: Overrides = ()
    """`DiffusionConfig` fields this tier sets for every method."""
    encoder: Overrides = ()
    """`EncoderConfig` fields this tier sets for every method."""
    train: Overrides = ()
    """`TrainConfig` fields this tier sets for every method (besides ``steps``)."""
    ptp_diffusion: Overrides = ()
    """What this tier sets on top of `diffusion` for the long-context (PTP) transformer head."""
    rgb_encoder: Overrides = ()
    """What this tier sets on top of `encoder` for the camera method (`rgb`) alone; PTP, whose frozen image
    encoder is an `rgb` run's, keeps `encoder`."""
    rgb_train: Overrides = ()
    """What this tier sets on top of `train` for the camera method (`rgb`) alone."""
    rgb_resnet_width: int | None = None
    """The image encoder's ResNet width for the camera methods (None: the config's default)."""
    graph_appearance: str | None = None
    """Where the graph methods' node appearance comes from (`EncoderConfig.appearance`; None: the config's
    default, learned end to end)."""
    prediction_type: str | None = None
    """The diffusion target of the camera and graph methods (None: the config's default)."""
    prediction_type_lowdim: str | None = None
    """The diffusion target of the privileged-state method (None: the config's default)."""
    hidden_proprio: tuple[str, ...] = ()
    """Parts of the robot's proprioception (the env's `proprio_parts` names) the camera and graph methods do not
    read, on every task whose robot has them (`sg_bench.agents.presets.with_task`)."""
    mobile_state_frame: str = "world"
    """The frame of the privileged-state method's object poses on the mobile-base tasks (the Spot tasks'
    ``state_frame``: ``"world"`` or ``"body"``, the robot's base frame; `sg_bench.agents.presets.with_task`, where
    `ObsConfig` checks the value)."""
    mobile_centroid_frame: str = "world"
    """The frame in which the graph methods read their nodes' centroids on the mobile-base tasks
    (`ObsConfig.centroid_frame`: ``"world"``, the wrapper's, or ``"body"``, seen from the robot's base by its
    odometry; `sg_bench.agents.presets.with_task`)."""
    mobile_centroid_symlog: float = 0.0
    """The graph methods' centroid symlog scale on the mobile-base tasks (`ObsConfig.centroid_symlog`; 0: linear)."""

    def __post_init__(self):
        if self.demos is not None and self.demos < 1:
            raise ConfigError(f"tier {self.name}: demos={self.demos} must be >= 1 (or None for the paper's counts)")
        for field in ("image_size", "eval_episodes"):
            if getattr(self, field) < 1:
                raise ConfigError(f"tier {self.name}: {field}={getattr(self, field)} must be >= 1")

    def budget_for(self, lowdim: bool) -> Budget:
        return self.budget_lowdim if lowdim else self.budget

    def steps_for(self, lowdim: bool) -> int:
        """The training steps before a store is known (the budget's `steps`)."""
        return self.budget_for(lowdim).steps

    def eval_every_for(self, lowdim: bool, steps: int) -> int:
        """The in-training evaluation period of a `steps`-step schedule."""
        return self.budget_for(lowdim).eval_every(steps, int(dict(self.train).get("eval_every", 0)))


TIERS: dict[str, Tier] = {
    "smoke": Tier(
        "smoke", demos=4, image_size=64, eval_episodes=2, budget=Budget(20), budget_lowdim=Budget(20),
        diffusion=(("down_dims", (16, 32)), ("n_groups", 4), ("step_embed_dim", 16), ("num_inference_steps", 4),
                   ("horizon", 8), ("n_action_steps", 4), ("t_width", 32), ("t_layers", 1), ("t_heads", 2)),
        encoder=(("hidden", 32), ("out_dim", 16), ("d_model", 16), ("n_heads", 2), ("n_layers", 1),
                 ("crop_channels", (8, 16))),
        train=(("batch_size", 8), ("lr", 1e-3), ("warmup_steps", 2), ("val_episodes", 1), ("val_every", 10),
               ("log_every", 5), ("checkpoint_every", 10)),
        ptp_diffusion=(("n_obs_steps", 3), ("n_past_actions", 3), ("n_candidates", 3)), rgb_resnet_width=16,
    ),
    "quick": Tier(
        # The training length follows the store: 40 passes over its training windows, at least the 12k / 8k steps
        # the short tasks were calibrated at (about 38 passes over PineappleBowl's) and at most 30k steps. Measured
        # with the state policy: ThrowTrash 16 % of 50 after 16 passes -> 64 % after 40; HeatUpTea 0 % -> 38 %
        # after 26 (the cap); leaderboard/diagnostics/learnability.
        "quick", demos=200, image_size=64, eval_episodes=50,
        budget=Budget(12_000, epochs=40, max_steps=30_000, evals=6),
        budget_lowdim=Budget(8_000, epochs=40, max_steps=30_000, evals=6),
        diffusion=(("down_dims", (32, 64, 128)), ("n_groups", 8), ("step_embed_dim", 64),
                   ("num_inference_steps", 10), ("t_width", 128), ("t_layers", 3)),
        encoder=(("hidden", 256), ("out_dim", 64), ("d_model", 64), ("n_heads", 4), ("n_layers", 2),
                 ("crop_channels", (16, 32, 64))),
        train=(("batch_size", 64), ("lr", 1e-3), ("warmup_steps", 200), ("val_episodes", 8), ("val_every", 500),
               ("log_every", 50), ("checkpoint_every", 1000), ("eval_every", 2000), ("eval_episodes", 20)),
        # Measured on PineappleBowl: the state policy learns far faster predicting the clean chunk (sample: 94 % of
        # 50 after 8k steps; epsilon: 62 % after 12k), the camera and graph policies do not (scene_graph, sample:
        # 48 % after 8k; epsilon: 70 % after 12k), so each keeps what worked for it.
        # The graph methods' node appearance is pretrained once per run on the demos' crops and frozen (the paper's
        # e_i is a frozen embedding too): 1.2-1.8x the train steps per CPU-second of the learned crop CNN (the more,
        # the busier the machine), at 58 % of 50 on PineappleBowl against 70 % [56, 81] for scene_graph and 22 %
        # against 22 % for visible_objects
        # (leaderboard/diagnostics/train_step, leaderboard/robustness).
        # Spot's base velocity and leg joints are hidden from the camera and graph policies: with them the graph
        # policy on ThrowTrash repeats its own motion (a copycat shortcut) and turns back before the trash can is
        # in view in 5 of 8 seeds; without them it searches until it sees the can in 8 of 8, picks the box in 36 %
        # of 50 against 2 % and succeeds in 8 % against 0 % (leaderboard/diagnostics/ThrowTrash_proprio_drop).
        # The camera policy trains in bf16 autocast with its ResNet in channels-last layout: 1.33x the train steps
        # per CPU-second of float32 in the default layout, side by side on the same batches, and on FeedGiraffe
        # 44 % [31, 58] of 50 against 36 % [24, 50] (leaderboard/diagnostics/train_step, rgb_fast_step).
        rgb_resnet_width=16, rgb_encoder=(("channels_last", True),), rgb_train=(("bf16", True),),
        prediction_type="epsilon", prediction_type_lowdim="sample", graph_appearance="frozen",
        hidden_proprio=("base_velocity", "legs"),
        # The state policy reads the Spot tasks' object poses in the robot's base frame, where the offset of what
        # it grasps from its base is the state itself: ThrowTrash 64 % [50, 76] of 50 in the world frame -> 88 %
        # [76, 94] (30k steps, the tier's demos); HeatUpTea 30 % -> 35 % of 20 in training
        # (leaderboard/diagnostics/learnability).
        mobile_state_frame="body",
        # The graph methods read their nodes' centroids on the Spot tasks as seen from the base (by the odometry
        # pose in their proprio), through a symlog of scale 0.5 m: ThrowTrash's scene_graph in training, 20 seeds,
        # 0 % -> 50 % at 9880 steps and 15 % -> 90 % at 14820 against the world-frame recipe's seed-1 run, the
        # same budget, and 98 % [89, 100] of 50 against 20 % and 46 % for the world-frame seeds
        # (leaderboard/diagnostics/Spot_graph_base_frame).
        mobile_centroid_frame="body", mobile_centroid_symlog=0.5,
    ),
    "paper": Tier(
        "paper", demos=None, image_size=128, eval_episodes=100,
        # the paper's 200 epochs of the demos; at least 200 epochs of 300 demos of 110 steps
        budget=Budget(200 * 300 * 110 // 64, epochs=200), budget_lowdim=Budget(200 * 300 * 110 // 64, epochs=200),
        diffusion=(("down_dims", (256, 512, 1024)), ("num_inference_steps", 16), ("step_embed_dim", 128)),
        encoder=(("hidden", 512), ("out_dim", 256), ("d_model", 256), ("n_heads", 8), ("n_layers", 4)),
        train=(("batch_size", 64), ("lr", 1e-4), ("warmup_steps", 500), ("val_episodes", 10), ("val_every", 2000),
               ("checkpoint_every", 5000)),
    ),
}
TIER_NAMES = tuple(TIERS)


def get_tier(name: str) -> Tier:
    """The tier called `name`, or a `ConfigError` listing the tiers."""
    try:
        return TIERS[name]
    except KeyError:
        raise ConfigError(f"tier={name!r}: use one of {list(TIER_NAMES)}") from None


__all__ = ["TIERS", "TIER_NAMES", "Budget", "Tier", "get_tier"]
