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
from sg_bench.errors import ConfigError


def _expert_class(env_cls: type):
    from sg_bench.envs.experts.spot import SPOT_EXPERTS
    from sg_bench.envs.experts.tabletop import TABLETOP_EXPERTS

    experts = {**TABLETOP_EXPERTS, **SPOT_EXPERTS}
    for cls, expert in experts.items():
        if issubclass(env_cls, cls):
            return expert
    raise ValueError(f"no scripted expert for {env_cls.__name__}; experts exist for "
                     f"{sorted(c.__name__ for c in experts)}")


def make_expert(env: gym.Env, knowledge: str = "privileged", **options):
    """The scripted expert of `env`'s task (any wrapper stack around an sg_bench env) at knowledge level
    `knowledge` (one of `KNOWLEDGE`), with the script `options` its class offers (``OPTIONS``: each option's
    choices, the first the default); an option it does not offer, or a value not among the choices, is a
    `ConfigError` that lists them."""
    base = env.unwrapped
    cls = _expert_class(type(base))
    check_options(cls, options)
    return cls(base, check_knowledge(knowledge), **options)


def check_options(cls: type, options: dict) -> None:
    """Refuse (`ConfigError`, listing the choices) an option `cls` does not offer or a value it does not take."""
    offered: dict[str, tuple] = getattr(cls, "OPTIONS", {})
    for key, value in options.items():
        if key not in offered:
            raise ConfigError(f"expert option {key}={value!r}: {cls.__name__} offers "
                              + (", ".join(f"{k} ({'/'.join(map(str, v))})" for k, v in offered.items()) or "none"))
        if value not in offered[key]:
            raise ConfigError(f"expert option {key}={value!r}: choose one of {offered[key]}")


def expert_revision(env_id: str) -> int:
    """The revision of the scripted expert of registered task `env_id` (its class's ``revision``).

    An expert's behaviour change bumps it, so results of the old script are told apart from the new: expert
    reference rows carry it in their config (from revision 2 on; revision 1 is implicit, so rows written before
    revisions existed keep their config hash), and memory-demand rows carry it as ``expert_revision``."""
    from gymnasium.envs.registration import load_env_creator

    entry = gym.spec(env_id).entry_point
    creator = entry if callable(entry) else load_env_creator(entry)
    return int(_expert_class(creator).revision)


def current_revision(rows: list[dict]) -> list[dict]:
    """The expert rows (``env_id``, optional ``expert_revision``: 1 when absent) of each task's current revision."""
    revisions = {env_id: expert_revision(env_id) for env_id in {r["env_id"] for r in rows}}
    return [r for r in rows if r.get("expert_revision", 1) == revisions[r["env_id"]]]


__all__ = ["KNOWLEDGE", "Belief", "current_revision", "expert_revision", "make_expert"]
