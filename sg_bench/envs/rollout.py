"""The one episode loop: collection, rollout, view, expert evaluation and policy evaluation all step envs here.

`run_episode(env, policy, seed)` resets `env` with `seed`, calls ``policy.reset(seed=seed)``, and steps until the
episode ends
(or `max_steps`). It returns an `EpisodeRecord`: the final subtask record, step count and wall time split by
component: the task env's own step (physics and rendering, timed at ``env.unwrapped.step``), perception (the
time spent in the wrappers around it: the scene-graph wrapper's detection, tracking and features when the
stack holds `SceneGraphObservation`, a few microseconds of gymnasium's own wrappers otherwise) and the policy.

The policy follows the one contract of `sg_bench.envs.policy` (``reset(seed)``, ``act(obs, info)``): experts,
learned agents and users' policies alike. An action of the wrong shape, not numeric or with NaN raises a
`PolicyError` naming the episode's seed and the step. Callers that need per-step data pass hooks:

    before_step(t, obs, info)   the world is in the state `obs` shows (record sim state, ground truth, frames)
    on_step(step)               after each env step, with a `Step` (obs, action, reward, next_obs, info, flags)
    on_reset(obs, info)         once, after the reset

Each hook argument takes one callable or a sequence of them. No torch here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sg_bench.envs.policy import check_action, check_policy
from sg_bench.errors import ConfigError
from sg_bench.processes import run_on_workers

EVAL_SEED = 100_000
"""First evaluation seed: every method is evaluated on seeds ``EVAL_SEED + k``; demos are collected from seeds
0, 1, ... (at most a few thousand), so no evaluation episode repeats a training scene."""
VALIDATION_SEED = 50_000
"""First validation seed: in-training evaluations and recipe search run on seeds ``VALIDATION_SEED + k``, disjoint
from the demos' seeds and from the leaderboard's evaluation seeds, so choosing a recipe never looks at the test."""


@dataclass
class Step:
    """One transition: `action` was chosen from `obs` (after `info_before`) and led to `next_obs`, `info`."""

    t: int
    obs: dict
    info_before: dict
    action: np.ndarray
    reward: float
    next_obs: dict
    info: dict
    terminated: bool
    truncated: bool

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


@dataclass
class EpisodeRecord:
    """What one episode did. Times are totals in seconds; `ms_per_step` gives per-step means."""

    seed: int
    steps: int
    success: bool
    subtasks_completed: int
    subtask_names: tuple[str, ...]
    subtask_success: tuple[bool, ...]
    terminated: bool
    truncated: bool
    env_s: float
    perception_s: float
    policy_s: float
    reset_s: float
    wall_s: float
    final_info: dict = field(repr=False, default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)
    """Filled by the caller's hooks (e.g. the out-of-view stretch of a task's decisive object)."""

    def ms_per_step(self) -> dict[str, float]:
        """Mean milliseconds per step: env (physics + rendering), perception (graph wrapper), policy."""
        n = max(self.steps, 1)
        return {"env_ms": 1e3 * self.env_s / n, "perception_ms": 1e3 * self.perception_s / n,
                "policy_ms": 1e3 * self.policy_s / n}


class _InnerStepTimer:
    """Times the task env's own ``step`` (``env.unwrapped.step``) for one episode.

    The timed method is set on the instance and removed afterwards; wrappers reach it through ``self.env.step``.
    The envs layer cannot import the wrappers, so wrapper time is what a step costs beyond this.
    """

    def __init__(self, env: gym.Env):
        self.base = env.unwrapped
        self.total = 0.0

    def __enter__(self):
        step = type(self.base).step.__get__(self.base)

        def timed(action):
            t0 = time.perf_counter()
            try:
                return step(action)
            finally:
                self.total += time.perf_counter() - t0

        self.base.step = timed
        return self

    def __exit__(self, *exc):
        self.base.__dict__.pop("step", None)
        return False


def _hooks(h) -> list[Callable]:
    if h is None:
        return []
    if callable(h):
        return [h]
    if isinstance(h, Sequence):
        return list(h)
    raise TypeError(f"a hook must be a callable or a sequence of callables, got {type(h).__name__}")


def run_episode(env: gym.Env, policy, seed: int, on_step=None, *, before_step=None, on_reset=None,
                max_steps: int | None = None, options: dict | None = None) -> EpisodeRecord:
    """Run one episode of `policy` in `env` from ``env.reset(seed=seed)``; see the module docstring.

    `max_steps` stops early (the record then has ``truncated=True``) for callers that need a shorter episode
    than the env's own limit. Actions for a `Box` action space are checked and cast to its dtype before the env
    sees them (what the env runs and what a recorder stores is the same array).
    """
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"max_steps={max_steps} must be >= 1 (or None for the env's own limit)")
    check_policy(policy)
    before_hooks, step_hooks, reset_hooks = _hooks(before_step), _hooks(on_step), _hooks(on_reset)
    box = env.action_space if isinstance(env.action_space, gym.spaces.Box) else None
    step_s = policy_s = 0.0
    wall0 = time.perf_counter()
    with _InnerStepTimer(env) as inner:
        obs, info = env.reset(seed=int(seed), options=options)
        policy.reset(seed=int(seed))
        reset_s = time.perf_counter() - wall0
        for hook in reset_hooks:
            hook(obs, info)
        t, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            for hook in before_hooks:
                hook(t, obs, info)
            t0 = time.perf_counter()
            action = policy.act(obs, info)
            if box is not None:
                action = check_action(action, box, seed, t)
            t1 = time.perf_counter()
            next_obs, reward, terminated, truncated, next_info = env.step(action)
            t2 = time.perf_counter()
            policy_s += t1 - t0
            step_s += t2 - t1
            t += 1
            if max_steps is not None and t >= max_steps and not terminated:
                truncated = True
            step = Step(t - 1, obs, info, action, float(reward), next_obs, next_info, bool(terminated),
                        bool(truncated))
            for hook in step_hooks:
                hook(step)
            obs, info = next_obs, next_info
        env_s = inner.total
    return EpisodeRecord(  # a third-party env without the sg_bench info keys: no success, no subtasks
        seed=int(seed), steps=t, success=bool(info.get("is_success", False)),
        subtasks_completed=int(info.get("subtasks_completed", 0)), subtask_names=tuple(info.get("subtask_names", ())),
        subtask_success=tuple(bool(x) for x in info.get("subtask_success", ())),
        terminated=bool(terminated), truncated=bool(truncated), env_s=env_s, perception_s=max(step_s - env_s, 0.0),
        policy_s=policy_s, reset_s=reset_s, wall_s=time.perf_counter() - wall0, final_info=info)


def run_episodes(make_runner: Callable[..., Any], args: tuple, items: Sequence[tuple], workers: int = 1
                 ) -> Iterator[Any]:
    """The one multi-episode runner: yield ``runner.run(*item)`` for every item (an episode's seed and whatever
    else it needs), where ``runner = make_runner(*args)`` holds an env and a policy built once.

    With ``workers == 1`` (or a single item) one runner runs here, items in order, and is closed (``close()``, if
    it has one) at the end; with more, each of `workers` spawned processes builds its own runner
    (`sg_bench.processes.run_on_workers`: `make_runner` and `args` must pickle) and results come in the order
    they finish. A runner's episode depends on its item only (the seed fixes the scene and the policy's noise),
    not on the process, so the two give the same records but for their timings.
    """
    if workers < 1:
        raise ConfigError(f"workers={workers}: use at least 1 process")
    if workers == 1 or len(items) <= 1:
        runner = make_runner(*args)
        try:
            for item in items:
                yield runner.run(*item)
        finally:
            close = getattr(runner, "close", None)
            if callable(close):
                close()
    else:
        yield from run_on_workers(make_runner, args, items, workers)


__all__ = ["EVAL_SEED", "VALIDATION_SEED", "EpisodeRecord", "Step", "run_episode", "run_episodes"]
