"""The measurements besides policy evaluation that write rows: expert success over many seeds, and memory demand
(expert success at three knowledge levels with how long the decisive objects stay out of view).

Both are resumable JSON-lines logs written through `ResultsLog` (a rerun skips the rows already there; a line cut
short by a killed run is redone), each row carrying the provenance every result row carries.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

from sg_bench.bench.results import ResultsLog
from sg_bench.envs.experts import current_revision, expert_revision, make_expert
from sg_bench.envs.experts.memory_demand import markdown_table, row_key, run, summarise
from sg_bench.envs.rollout import run_episode
from sg_bench.provenance import provenance


def _expert_key(row: dict[str, Any]) -> tuple:
    return row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True), row["seed"], row.get("expert_revision", 1)


def expert_success(env_ids: Iterable[str], env_kwargs: dict, seeds: Iterable[int], out: str | Path,
                   progress: bool = True) -> list[dict[str, Any]]:
    """One row per (env, kwargs, seed, expert revision) of the privileged expert in state mode, appended to `out`;
    returns the rows of the current expert revisions (older revisions stay in the file)."""
    log = ResultsLog(out)
    done = {_expert_key(r) for r in log.rows()}
    meta = provenance()
    seeds = list(seeds)
    for env_id in env_ids:
        env = gym.make(env_id, obs_mode="state", **env_kwargs)
        expert, revision = make_expert(env), expert_revision(env_id)
        key = json.dumps(env_kwargs, sort_keys=True)
        todo = [s for s in seeds if (env_id, key, s, revision) not in done]
        for seed in tqdm(todo, desc=env_id, disable=not progress):
            rec = run_episode(env, expert, seed)
            info = rec.final_info
            log.append({"env_id": env_id, "env_kwargs": env_kwargs, "expert_revision": revision, "seed": seed,
                        "steps": rec.steps, "success": bool(info["is_success"]),
                        "subtasks_completed": int(info["subtasks_completed"]),
                        "subtask_success": [bool(x) for x in info["subtask_success"]],
                        "wall_s": round(rec.wall_s, 3), **meta})
        env.close()
    return current_revision(log.rows())


def expert_summary(rows: list[dict[str, Any]]) -> str:
    """A plain-text table per (env, kwargs): episodes, success, mean and max steps."""
    groups: dict[tuple, list] = {}
    for row in rows:
        groups.setdefault((row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True)), []).append(row)
    lines = [f"{'env':32s} {'kwargs':18s} {'episodes':>8s} {'success':>8s} {'mean steps':>10s} {'max steps':>9s}"]
    for (env_id, kw), rs in sorted(groups.items()):
        succ = sum(r["success"] for r in rs) / len(rs)
        steps = [r["steps"] for r in rs]
        lines.append(f"{env_id:32s} {kw:18s} {len(rs):8d} {succ:8.1%} {sum(steps) / len(steps):10.1f} "
                     f"{max(steps):9d}")
    return "\n".join(lines)


def memory_demand(env_ids: Iterable[str], env_kwargs: dict | None, seeds: Iterable[int], levels: tuple[str, ...],
                  out: str | Path, progress: Callable | None = None) -> str:
    """One row per (env, scenario, knowledge, seed) appended to `out` (`env_kwargs` None: each task's scenarios);
    returns the markdown summary of every row in the file."""
    log = ResultsLog(out)
    done = {row_key(r) for r in log.rows()}
    meta = provenance()
    for row in run(list(env_ids), env_kwargs, seeds, levels, done, progress):
        log.append({**row, **meta})
    return markdown_table(summarise(log.rows()))


__all__ = ["expert_success", "expert_summary", "memory_demand"]
