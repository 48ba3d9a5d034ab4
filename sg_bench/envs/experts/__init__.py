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


__all__ = ["make_expert"]
