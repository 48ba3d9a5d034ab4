"""Scripted experts: ``make_expert(env, knowledge=...)`` returns an object with ``reset()`` and
``act(obs, info) -> action``.

Experts read object state through a `Belief` (``belief.py``) gated by `knowledge`: ``"privileged"`` (the true
state; what demos are collected with), ``"observed"`` (as last seen by the observation cameras) or
``"memoryless"`` (what is in view now, guesses for the rest). The robot's own state is read from ``env.unwrapped``.
They drive the robot through the same action interface a policy uses, so their demos are physically real.
"""

from __future__ import annotations

import gymnasium as gym

from sg_bench.envs.experts.belief import KNOWLEDGE, Belief, check_knowledge


def make_expert(env: gym.Env, knowledge: str = "privileged"):
    """The scripted expert of `env`'s task (any wrapper stack around an sg_bench env) at knowledge level
    `knowledge` (one of `KNOWLEDGE`)."""
    from sg_bench.envs.experts.spot import SPOT_EXPERTS
    from sg_bench.envs.experts.tabletop import TABLETOP_EXPERTS

    base = env.unwrapped
    experts = {**TABLETOP_EXPERTS, **SPOT_EXPERTS}
    for cls, expert in experts.items():
        if isinstance(base, cls):
            return expert(base, check_knowledge(knowledge))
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


__all__ = ["KNOWLEDGE", "Belief", "expert_episode", "make_expert"]
