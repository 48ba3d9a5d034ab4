"""Whether a learned cell was trained under its tier's current recipe.

A tier's recipe for a method on a task is the agent config the sweep would train now: the method's preset at the
tier (`sg_bench.agents.make_config`), the tier's task rules (`with_task`) and its training budget resolved for the
cell's demo store (`sg_bench.agents.dataset.with_windows`). A result row records the config its checkpoint was
trained with (``config.policy.agent_config``) and, since the recipe check exists, the store's training windows
(``config.policy.train_windows``). Comparing the two says, per row:

- ``current``: the row's config is what the tier trains now;
- ``earlier``: it is not (another preset, budget or task rule: the cell predates a change of the recipe; rerun it);
- ``unverified``: all but the training length agrees, and the store's windows are not known from this row or
  from another row of the same store (rows written before the windows were recorded).

Rows of experts and submitted policies have no recipe (None).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from functools import cache
from typing import Any

from sg_bench.errors import ConfigError

CURRENT, EARLIER, UNVERIFIED = "current", "earlier", "unverified"
RECIPES = (CURRENT, UNVERIFIED, EARLIER)
"""From best to worst: a cell's recipe is its worst row's."""
LENGTH_FIELDS = ("steps", "warmup_steps", "eval_every")
"""The `TrainConfig` fields the budget sets from the store; the rest of a config does not depend on it."""


def _agent_config(row: dict[str, Any]) -> dict[str, Any] | None:
    policy = (row.get("config") or {}).get("policy") or {}
    cfg = policy.get("agent_config")
    return cfg if isinstance(cfg, dict) and not policy.get("submitted") else None


def _window_shape(agent_config: dict[str, Any]) -> tuple:
    """What a store's training-window count depends on besides the store: the actions a window needs beyond its
    current step and the held-out episodes (`sg_bench.agents.dataset.windows_of`, `count_train_windows`)."""
    from sg_bench.agents.config import config_from_dict

    cfg = config_from_dict(agent_config)
    d = cfg.diffusion
    return d.window - d.exec_offset - d.n_action_steps, cfg.train.val_episodes


def _key(row: dict[str, Any], agent_config: dict[str, Any]) -> tuple | None:
    """The store and window shape of a row's checkpoint (None: not known, or a config this version cannot read)."""
    fingerprint = (row.get("config") or {}).get("policy", {}).get("dataset_fingerprint")
    if fingerprint is None:
        return None
    try:
        return fingerprint, *_shape_of(json.dumps(agent_config, sort_keys=True))
    except (ConfigError, KeyError, TypeError, ValueError):
        return None


@cache
def _shape_of(agent_config_json: str) -> tuple:
    return _window_shape(json.loads(agent_config_json))


@cache
def _expected(method: str, tier: str, env_id: str, seed: int, windows: int | None) -> dict[str, Any]:
    """The config the tier trains now for this cell (with `windows` None: its training length left unresolved)."""
    from sg_bench.agents import make_config
    from sg_bench.agents.config import config_to_dict
    from sg_bench.agents.dataset import with_windows
    from sg_bench.agents.presets import with_task

    cfg = with_task(make_config(method, tier, seed=seed), env_id)
    if windows is not None:
        cfg = with_windows(cfg, windows)
    return json.loads(json.dumps(config_to_dict(cfg)))


def _without_length(cfg: dict[str, Any]) -> dict[str, Any]:
    return cfg | {"train": {k: v for k, v in cfg.get("train", {}).items() if k not in LENGTH_FIELDS}}


def recipe_of(agent_config: dict[str, Any], env_id: str, windows: int | None) -> str:
    """``current``, ``earlier`` or ``unverified`` (see the module) for a checkpoint trained with `agent_config` on
    `env_id`, from a store of `windows` training windows (None: not known)."""
    try:
        method, tier, seed = agent_config["method"], agent_config["tier"], int(agent_config["train"]["seed"])
        now = _expected(method, tier, env_id, seed, None)
    except (KeyError, TypeError, ValueError, ConfigError):  # a method or tier this version does not have
        return EARLIER
    row = json.loads(json.dumps(agent_config))
    if _without_length(row) != _without_length(now):
        return EARLIER
    if windows is None:
        return UNVERIFIED
    return CURRENT if row == _expected(method, tier, env_id, seed, int(windows)) else EARLIER


def row_recipes(rows: Iterable[dict[str, Any]]) -> list[str | None]:
    """Each row's recipe (None where it has none: experts, submitted policies). A row without its store's windows
    takes them from another row of the same store and window shape that has them."""
    rows = list(rows)
    configs = [_agent_config(r) for r in rows]
    known: dict[tuple, int] = {}
    for r, cfg in zip(rows, configs, strict=True):
        windows = (r.get("config") or {}).get("policy", {}).get("train_windows")
        if cfg is not None and windows is not None and (key := _key(r, cfg)) is not None:
            known[key] = int(windows)
    out: list[str | None] = []
    memo: dict[tuple, str] = {}
    for r, cfg in zip(rows, configs, strict=True):
        if cfg is None:
            out.append(None)
            continue
        windows = (r.get("config") or {}).get("policy", {}).get("train_windows")
        if windows is None:
            key = _key(r, cfg)
            windows = known.get(key) if key is not None else None
        memo_key = (json.dumps(cfg, sort_keys=True), r.get("env_id"), windows)
        if memo_key not in memo:
            memo[memo_key] = recipe_of(cfg, r.get("env_id"), windows)
        out.append(memo[memo_key])
    return out


def worst(recipes: Iterable[str | None]) -> str | None:
    """A cell's recipe: its worst row's (None: no row has one)."""
    ranks = [RECIPES.index(r) for r in recipes if isinstance(r, str)]  # None or NaN: no recipe
    return RECIPES[max(ranks)] if ranks else None


__all__ = ["CURRENT", "EARLIER", "RECIPES", "UNVERIFIED", "recipe_of", "row_recipes", "worst"]
