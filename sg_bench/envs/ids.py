"""Env ids as users type them: ``PineappleBowl-v0`` means ``sg_bench/PineappleBowl-v0``; an unknown id is
refused with the closest registered ones. Every `sg-bench` verb and `sg_bench.make` resolve ids here."""

from __future__ import annotations

import difflib

import gymnasium as gym

from sg_bench.errors import UnknownEnvError

NAMESPACE = "sg_bench"


def resolve_env_id(env_id: str) -> str:
    """The registered gymnasium id that `env_id` names: itself, or ``sg_bench/<env_id>`` for a short sg_bench id.

    Raises `UnknownEnvError` with up to three close matches (sg_bench ids first) when neither is registered.
    """
    registry = gym.envs.registry
    if env_id in registry:
        return env_id
    prefixed = f"{NAMESPACE}/{env_id}"
    if prefixed in registry:
        return prefixed
    ours = sorted(k for k in registry if k.startswith(NAMESPACE + "/"))
    short = {k.split("/", 1)[1]: k for k in ours}
    # Match the short sg_bench names and every registered id, ignoring case; sg_bench ids are listed first.
    candidates = {**{name.lower(): full for name, full in short.items()}, **{k.lower(): k for k in ours}}
    others = {k.lower(): k for k in registry if k not in ours}
    query = env_id.lower()
    close = [candidates[m] for m in difflib.get_close_matches(query, list(candidates), n=3, cutoff=0.6)]
    close += [others[m] for m in difflib.get_close_matches(query, list(others), n=3, cutoff=0.75)]
    close = list(dict.fromkeys(close))[:3]
    hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
    raise UnknownEnvError(f"unknown env id {env_id!r}: {hint}`sg-bench list` shows the sg_bench tasks "
                          f"({', '.join(short)}; the 'sg_bench/' prefix may be left out)")


def make(env_id: str, **kwargs) -> gym.Env:
    """`gymnasium.make` after `resolve_env_id` (so ``make("PineappleBowl-v0")`` works)."""
    return gym.make(resolve_env_id(env_id), **kwargs)
