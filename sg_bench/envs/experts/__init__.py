"""Scripted experts: ``make_expert(env)`` returns an object with ``reset()`` and ``act(obs, info) -> action``.

Experts read privileged state through ``env.unwrapped`` only (never the observation), and drive the robot
through the same action interface a policy uses, so their demos are physically real.
"""

from __future__ import annotations

import gymnasium as gym


def make_expert(env: gym.Env):
    """The scripted expert of `env`'s task (any wrapper stack around an sg_bench env)."""
    from sg_bench.envs.experts.spot import SPOT_EXPERTS
    from sg_bench.envs.experts.tabletop import TABLETOP_EXPERTS

    base = env.unwrapped
    experts = {**TABLETOP_EXPERTS, **SPOT_EXPERTS}
    for cls, expert in experts.items():
        if isinstance(base, cls):
            return expert(base)
    raise ValueError(f"no scripted expert for {type(base).__name__}; experts exist for "
                     f"{sorted(c.__name__ for c in experts)}")


def expert_episode(env: gym.Env, expert, seed: int):
    """Reset `env` with `seed` and let `expert` act until the episode ends.

    Yields ``(obs, info, terminated, truncated)``: first for the reset (both flags False), then after every step.
    """
    obs, info = env.reset(seed=seed)
    expert.reset()
    yield obs, info, False, False
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        done = terminated or truncated
        yield obs, info, terminated, truncated


__all__ = ["expert_episode", "make_expert"]
