"""Measured memory demand: each task's expert at the three knowledge levels, and how long its decisive objects
stay out of view.

One row per (task, scenario, knowledge, seed): success, per-subtask success, and for each of the task's
decisive objects (the task's ``decisive_objects()``: what must be remembered) the share of steps it was out of
view of every observation camera and its longest out-of-view stretch. `summarise` folds the rows into one line
per (task, scenario, knowledge); `markdown_table` writes them as the README's table.

Rows carry the expert's revision (`expert_revision`; rows without one are revision 1): a changed script is
measured afresh, and `summarise` reads only the rows of each task's current revision.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict

import gymnasium as gym
import numpy as np

from sg_bench.envs import ALL_IDS, scenarios
from sg_bench.envs.experts import KNOWLEDGE, current_revision, expert_revision, make_expert
from sg_bench.envs.rollout import run_episode


def measure_episode(env: gym.Env, expert, seed: int) -> dict:
    """Run `expert` for one episode of `env` from `seed`; the row's measured fields (no metadata)."""
    t0 = time.perf_counter()
    rec = run_episode(env, expert, seed)
    steps, info = rec.steps, rec.final_info
    base, belief = env.unwrapped, expert.belief
    objects = {name: belief.out_of_view_stats(name, base.control_hz) for name in base.decisive_objects()}
    return {"seed": seed, "steps": steps, "success": bool(info["is_success"]),
            "subtasks_completed": int(info["subtasks_completed"]),
            "subtask_names": list(info["subtask_names"]),
            "subtask_success": [bool(x) for x in info["subtask_success"]],
            "objects": {n: {k: v if isinstance(v, int) else round(float(v), 4) for k, v in s.items()}
                        for n, s in objects.items()},
            "wall_s": round(time.perf_counter() - t0, 3)}


def row_key(row: dict) -> tuple:
    return (row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True), row["knowledge"], row["seed"],
            row.get("expert_revision", 1))


def run(env_ids, kwargs: dict | None, seeds, knowledge=KNOWLEDGE, done=frozenset(), progress=None):
    """Yield a row for every (task, scenario, knowledge, seed) not in `done` (keys as `row_key`).

    `kwargs=None` measures each task's `scenarios`; a dict measures that one scenario."""
    for env_id in env_ids:
        for scenario in (scenarios(env_id) if kwargs is None else (kwargs,)):
            env = gym.make(env_id, obs_mode="state", **scenario)
            key, revision = json.dumps(scenario, sort_keys=True), expert_revision(env_id)
            for level in knowledge:
                todo = [s for s in seeds if (env_id, key, level, s, revision) not in done]
                if not todo:
                    continue
                expert = make_expert(env, level)
                for seed in (progress(todo, f"{env_id} {key} {level}") if progress else todo):
                    yield {"env_id": env_id, "env_kwargs": scenario, "knowledge": level,
                           "expert_revision": revision, **measure_episode(env, expert, seed)}
            env.close()


def summarise(rows: list[dict]) -> list[dict]:
    """One line per (task, scenario, knowledge): episodes, success, per-subtask success, and per decisive object
    the mean out-of-view share and the longest out-of-view stretch over the episodes (steps and seconds)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in current_revision(rows):
        groups[row["env_id"], json.dumps(row["env_kwargs"], sort_keys=True), row["knowledge"]].append(row)
    out = []
    order = {env_id: k for k, env_id in enumerate(ALL_IDS)}
    for (env_id, kw, level), rs in sorted(groups.items(), key=lambda g: (order.get(g[0][0], len(order)), g[0][1],
                                                                          KNOWLEDGE.index(g[0][2]))):
        objects = {}
        names = dict.fromkeys(n for r in rs for n in r["objects"])  # FeedAnimals: the animal of each episode
        for name in names:
            stats = [r["objects"][name] for r in rs if name in r["objects"]]
            objects[name] = {"out_of_view_share": float(np.mean([s["out_of_view_share"] for s in stats])),
                             "longest_out_steps": int(max(s["longest_out_steps"] for s in stats)),
                             "longest_out_s": float(max(s["longest_out_s"] for s in stats))}
        out.append({"env_id": env_id, "env_kwargs": json.loads(kw), "knowledge": level, "episodes": len(rs),
                    "success": float(np.mean([r["success"] for r in rs])),
                    "subtask_names": rs[0]["subtask_names"],
                    "subtask_success": np.mean([r["subtask_success"] for r in rs], axis=0).tolist(),
                    "objects": objects})
    return out


def markdown_table(summary: list[dict]) -> str:
    """The README's table: one row per (task, scenario), the three levels side by side (success, then
    per-subtask success in subtask order), and the decisive objects' out-of-view figures from the observed runs."""
    by_task: dict[tuple, dict] = defaultdict(dict)
    for s in summary:
        by_task[s["env_id"], json.dumps(s["env_kwargs"], sort_keys=True)][s["knowledge"]] = s
    lines = ["| task | scenario | fewest episodes | privileged | observed | memoryless | decisive object: out of view "
             "(share of steps; longest stretch) |", "|---|---|---:|---:|---:|---:|---|"]
    for (env_id, kw), levels in by_task.items():
        cells = " | ".join(_level_cell(levels.get(k)) for k in KNOWLEDGE)  # the header's order
        ref = levels.get("observed") or next(iter(levels.values()))
        objs = "; ".join(f"{n}: {o['out_of_view_share']:.0%}; {o['longest_out_steps']} steps "
                         f"({o['longest_out_s']:.1f} s)" for n, o in ref["objects"].items())
        scenario = ", ".join(f"{k}={v}" for k, v in json.loads(kw).items()) or "default"
        n = min(s["episodes"] for s in levels.values())
        lines.append(f"| `{env_id.split('/')[-1]}` | {scenario} | {n} | {cells} | {objs} |")
    return "\n".join(lines)


def _level_cell(s: dict | None) -> str:
    """One knowledge level's cell of `markdown_table`: success, then per-subtask success; "-" where it did not run."""
    if s is None:
        return "-"
    subs = " / ".join(f"{v:.0%}" for v in s["subtask_success"])
    return f"**{s['success']:.0%}** of {s['episodes']} ({subs})"
