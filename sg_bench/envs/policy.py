"""The policy contract: what acts in an episode, for every caller (experts, the learned agents, a user's policy).

A policy has two methods, and the one episode loop (`sg_bench.envs.rollout.run_episode`) calls both itself::

    reset(seed: int | None = None) -> None     before each episode, with the episode's seed (for the policy's
                                               own randomness: sampling noise, exploration)
    act(obs: dict, info: dict) -> action       one action for the observation `obs` (and the env's `info` of the
                                               same step), an array of the action space's shape

It may also declare what it observes (`ObservationSpec`, as its ``observation`` attribute or its factory's): the
env's observation mode, the camera size and the scene-graph wrapper's settings. Evaluation builds that env
stack, then calls the policy's factory with a `PolicySpec` of the env it will run in.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sg_bench.errors import ConfigError, SgBenchError


@runtime_checkable
class Policy(Protocol):
    def reset(self, seed: int | None = None) -> None:
        """Called by the episode loop before each episode, with the episode's seed."""

    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> np.ndarray:
        """One action for observation `obs` (the env's `info` of the same step beside it)."""


@dataclass(frozen=True)
class ObservationSpec:
    """What a policy observes: the env stack evaluation builds for it."""

    obs_mode: str = "rgbd"
    """``"rgbd"`` (cameras: rgb, depth, segmentation, plus ``proprio``) or ``"state"`` (privileged low-dim state)."""
    image_size: int = 128
    """Camera images are ``image_size`` x ``image_size`` (rgbd only)."""
    scene_graph: Mapping[str, Any] | None = None
    """Keyword arguments of `SceneGraphObservation` (e.g. ``{"memory": True}``); None: no scene-graph wrapper."""

    def __post_init__(self):
        if self.obs_mode not in ("rgbd", "state"):
            raise ConfigError(f"obs_mode={self.obs_mode!r}: use 'rgbd' or 'state'")
        if self.image_size < 8:
            raise ConfigError(f"image_size={self.image_size}: use 8 pixels or more")
        if self.scene_graph is not None and self.obs_mode != "rgbd":
            raise ConfigError("the scene-graph wrapper reads cameras: use obs_mode='rgbd' with scene_graph")


@dataclass(frozen=True)
class PolicySpec:
    """What a policy factory is told about the env its policy will act in."""

    env_id: str
    env_kwargs: dict[str, Any]
    observation_space: Any
    action_space: Any
    max_episode_steps: int | None
    instruction: str | None
    observation: ObservationSpec = field(default_factory=ObservationSpec)


class PolicyError(SgBenchError, RuntimeError):
    """A policy that broke the contract or failed during an episode: the message names the episode and step."""


def check_policy(policy: Any, where: str = "the policy") -> Policy:
    """`policy` if it has callable ``reset`` and ``act``; otherwise a `ConfigError` that says what is missing."""
    missing = [m for m in ("reset", "act") if not callable(getattr(policy, m, None))]
    if missing:
        raise ConfigError(f"{where} ({type(policy).__name__}) is not a Policy: it lacks {' and '.join(missing)}; "
                          "a policy has reset(seed=None) and act(obs, info) -> action (sg_bench.envs.policy)")
    return policy


def check_action(action: Any, space, seed: int, t: int) -> np.ndarray:
    """The action as an array of `space`'s dtype, or a `PolicyError` naming the episode (`seed`) and step `t`
    when its shape is wrong, it is not numeric or it holds NaN or inf."""
    try:
        a = np.asarray(action)
    except Exception as exc:  # noqa: BLE001 - whatever the policy returned
        raise PolicyError(f"episode seed {seed}, step {t}: the policy returned {type(action).__name__}, not an "
                          f"array ({exc})") from exc
    shape = getattr(space, "shape", None)
    if a.dtype.kind not in "iuf":
        raise PolicyError(f"episode seed {seed}, step {t}: the policy returned an action of dtype {a.dtype}; give "
                          f"real numbers of shape {shape}")
    if shape is not None and a.shape != tuple(shape):
        raise PolicyError(f"episode seed {seed}, step {t}: the policy returned an action of shape {a.shape}, the "
                          f"env takes {tuple(shape)}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a.reshape(-1))).tolist()
        raise PolicyError(f"episode seed {seed}, step {t}: the policy returned NaN or inf at indices {bad}")
    dtype = getattr(space, "dtype", None)
    return a.astype(dtype) if dtype is not None else a


__all__ = ["ObservationSpec", "Policy", "PolicyError", "PolicySpec", "check_action", "check_policy"]
