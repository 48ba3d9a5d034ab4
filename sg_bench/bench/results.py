"""Benchmark results: one JSON line per evaluated episode (the source of truth), the tidy table built from it,
and per-cell summaries with Wilson 95 % intervals.

A row holds what the episode did (subtasks, success, steps, ms per step of env / perception / policy, the
memory probe's out-of-view stretch) and where it came from (task, scenario, method, tier, seeds, config and its
hash, the command, git commit, machine). `ResultsLog` appends rows with one locked write per line, so a killed
run leaves at most a cut last line (skipped on reading, redone on resume) and parallel workers never interleave.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from scipy.stats import binomtest

from sg_bench.bench.attribution import had_fault
from sg_bench.bench.recipe import row_recipes, worst
from sg_bench.envs import scenario_kwarg, task_name
from sg_bench.errors import ConfigError
from sg_bench.provenance import provenance

# One cell of the benchmark grid; a row's cell plus its evaluation seed identifies an episode.
CELL_KEYS = ("task", "scenario", "method", "tier")
EPISODE_KEYS = ("env_id", "env_kwargs", "method", "tier", "train_seed", "config_hash", "seed")

# The scene graph's per-step stages (ms per step, from the row's perception_stage_ms) and its one-off extraction.
STAGES = ("detect", "associate", "features", "assemble")
STAGE_COLUMNS = (*(f"{s}_ms" for s in STAGES), "entity_extraction_ms")
COLUMNS = (
    "task", "scenario", "method", "tier", "train_seed", "seed", "subtasks_completed", "num_subtasks", "success",
    "steps", "truncated", "sim_unstable", "env_ms", "perception_ms", "policy_ms", "reset_ms", "wall_s",
    "subtask_names", "subtask_success", "memory_subtask", "memory_object", "out_of_view_steps", "failure",
    "perception_fault", "perception_noise", "perception_detector", "train_cpu_s", "train_steps", "grasped",
    "episode_info", "policy_error", "submitted", "recipe",
    *STAGE_COLUMNS,
    "env_id", "env_kwargs",
    "config_hash", "dataset_fingerprint", "command", "git_commit", "git_dirty", "machine", "python", "sg_bench_version",
)
def scenario_of(env_id: str, env_kwargs: dict) -> str:
    """The scenario label of an env config: ``num_toys=2`` for CleanTable, ``default`` otherwise; any other kwarg
    given joins it (``grip_in_proprio=True``, ``num_toys=2,grasp_mode=physical``), so that rows of an env built
    otherwise never share a cell with the task's own scenarios."""
    key = scenario_kwarg(env_id)
    parts = []
    if key is not None:
        value = env_kwargs.get(key)
        parts.append(f"{key}={value}" if value is not None else f"{key}=random")
    parts += [f"{k}={env_kwargs[k]}" for k in sorted(env_kwargs) if k != key]
    return ",".join(parts) or "default"


def config_hash(config: dict[str, Any]) -> str:
    """12 hex digits of the SHA-256 of the config as canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:12]


def episode_key(row: dict[str, Any]) -> tuple:
    """What identifies an evaluated episode (a resumed run skips rows with a key already in the log)."""
    return tuple(json.dumps(row.get(k), sort_keys=True) for k in EPISODE_KEYS)


@dataclass
class _Parsed:
    """What a process has read of one log: the complete rows up to `offset` (the end of the last whole line),
    their episode keys, and the bytes just before `offset` (to tell an append from a rewrite)."""

    inode: int
    offset: int
    tail: bytes
    rows: list[dict[str, Any]]
    keys: set[tuple]
    groups: dict[Callable, tuple[int, dict[Hashable, list[dict[str, Any]]]]] = field(default_factory=dict)
    """`ResultsLog.grouped`'s groups per key function, with how many of `rows` they hold."""


# Per process, per log path: a sweep asks every cell's done check of the same log, so each read parses only the
# lines appended since the last one.
_PARSED: dict[Path, _Parsed] = {}
_TAIL = 256


class ResultsLog:
    """Append-only JSON lines of episode rows at `path` (created with its folder on the first append)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def _parsed(self) -> _Parsed | None:
        """The log read so far, brought up to date: only the bytes after the last whole line read before are
        parsed, unless the file was replaced, cut or rewritten (then all of it is). A rewrite is told from an
        append by the inode, the size and the last bytes read; the log is append-only, so an edit elsewhere
        that keeps all three is not looked for."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return None
        try:
            st = os.fstat(fd)
            key = self.path.resolve()
            seen = _PARSED.get(key)
            if (seen is None or seen.inode != st.st_ino or st.st_size < seen.offset
                    or os.pread(fd, len(seen.tail), seen.offset - len(seen.tail)) != seen.tail):
                seen = _Parsed(st.st_ino, 0, b"", [], set())
            data = os.pread(fd, st.st_size - seen.offset, seen.offset)
        finally:
            os.close(fd)
        end = data.rfind(b"\n") + 1  # a cut last line is left for the next read, which sees it closed
        for line in data[:end].splitlines():
            try:
                row = json.loads(line)
            except ValueError:  # not JSON, or not UTF-8 (rows are written as ASCII)
                continue
            if isinstance(row, dict):
                seen.rows.append(row)
                seen.keys.add(episode_key(row))
        seen.offset += end
        seen.tail = (seen.tail + data[:end])[-_TAIL:]
        _PARSED[key] = seen
        return seen

    def rows(self) -> list[dict[str, Any]]:
        """The complete rows (a line cut short by a killed run is skipped: its episode is redone on resume).
        Each is a fresh top-level dict; nested values are shared with this process's cache of the log, so
        treat them as read-only."""
        seen = self._parsed()
        return [dict(r) for r in seen.rows] if seen else []

    def grouped(self, key: Callable[[dict[str, Any]], Hashable]) -> dict[Hashable, list[dict[str, Any]]]:
        """The complete rows by ``key(row)`` (rows whose key is None left out), kept per process and per `key`
        (give a module-level function) and brought up to date with the log, so that asking once per cell of a
        grid reads each row once. The rows are this process's cache of the log: read-only."""
        seen = self._parsed()
        if seen is None:
            return {}
        n, groups = seen.groups.get(key, (0, {}))
        for row in seen.rows[n:]:
            k = key(row)
            if k is not None:
                groups.setdefault(k, []).append(row)
        seen.groups[key] = (len(seen.rows), groups)
        return groups

    def done(self) -> set[tuple]:
        seen = self._parsed()
        return set(seen.keys) if seen else set()

    def append(self, row: dict[str, Any]) -> None:
        """Write one row as one line under an exclusive lock; a cut line left by a killed run is closed first."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(row, sort_keys=True) + "\n"
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                line = "\n" + line
            os.write(fd, line.encode())
            os.fsync(fd)
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def read_rows(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """Rows of several logs, each episode once (the first occurrence wins)."""
    seen, out = set(), []
    for path in paths:
        for row in ResultsLog(path).rows():
            key = episode_key(row)
            if key not in seen:
                seen.add(key)
                out.append(row)
    return out


def current_rows(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], dict[tuple, int]]:
    """The rows of each cell's current configuration, and how many rows per cell an older one left behind.

    A cell (task, scenario, method, tier, training seed) evaluated again under another config hash (a retrained
    checkpoint, a changed recipe, a moved run) is superseded: the config hash appended last for the cell is its
    current one. The log keeps every row (it is append-only); the leaderboard counts only current rows and says
    how many it set aside.
    """
    def cell(r):
        return (*(r.get(k) for k in CELL_KEYS), r.get("train_seed"))
    last = {cell(r): r.get("config_hash") for r in rows}
    kept, superseded = [], {}
    for r in rows:
        if r.get("config_hash") == last[cell(r)]:
            kept.append(r)
        else:
            superseded[cell(r)] = superseded.get(cell(r), 0) + 1
    return kept, superseded


def to_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """The tidy table: one row per episode, `COLUMNS` in order, sorted by cell and seed."""
    if not rows:
        return pd.DataFrame(columns=list(COLUMNS))
    missing = sorted({c for r in rows for c in ("task", "method", "tier", "seed", "success") if c not in r})
    if missing:
        raise ConfigError(f"result rows lack the columns {missing}: they were not written by sg_bench.bench.evaluate")
    def stages(r):
        ms = r.get("perception_stage_ms") or {}
        return {f"{k}_ms": ms.get(k) for k in STAGES} | \
            {"entity_extraction_ms": ms.get("entity_extraction_once")}
    def policy(r):
        return (r.get("config") or {}).get("policy") or {}
    extra = [{"perception_fault": had_fault(r.get("perception_errors")), "recipe": recipe,
              "dataset_fingerprint": policy(r).get("dataset_fingerprint"),
              "train_cpu_s": policy(r).get("checkpoint_cpu_s"),
              "train_steps": policy(r).get("checkpoint_step"),
              "submitted": policy(r) if policy(r).get("submitted") else None}
             for r, recipe in zip(rows, row_recipes(rows), strict=True)]
    df = pd.DataFrame([{c: r.get(c) for c in COLUMNS} | stages(r) | f for r, f in zip(rows, extra, strict=True)],
                      columns=list(COLUMNS))
    df["perception_fault"] = df["perception_fault"].astype("boolean")
    df["sim_unstable"] = df["sim_unstable"].astype("boolean")  # None: a row from before the env reported it
    for c in STAGE_COLUMNS:
        df[c] = df[c].astype("Float64")
    df["env_kwargs"] = [json.dumps(v, sort_keys=True) for v in df["env_kwargs"]]
    df["episode_info"] = [json.dumps(v, sort_keys=True) if v is not None else None for v in df["episode_info"]]
    df["train_seed"] = df["train_seed"].astype("Int64")
    df["out_of_view_steps"] = df["out_of_view_steps"].astype("Float64")
    df["train_cpu_s"] = df["train_cpu_s"].astype("Float64")
    df["train_steps"] = df["train_steps"].astype("Int64")
    return df.sort_values([*CELL_KEYS, "train_seed", "seed"], kind="stable").reset_index(drop=True)


def write_tables(df: pd.DataFrame, out_dir: str | Path, stem: str = "results") -> list[Path]:
    """`df` as ``<stem>.parquet`` and ``<stem>.csv`` (lists as JSON in the CSV); returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parquet, csv = out_dir / f"{stem}.parquet", out_dir / f"{stem}.csv"
    df.to_parquet(parquet, index=False)
    flat = df.copy()
    for col in ("subtask_names", "subtask_success", "grasped"):
        flat[col] = [json.dumps(list(v)) if v is not None else "" for v in flat[col]]
    flat.to_csv(csv, index=False, lineterminator="\n")
    return [parquet, csv]


def wilson(successes: int, n: int) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion (scipy's binomtest)."""
    if n <= 0:
        raise ConfigError("a Wilson interval needs at least one episode (n >= 1)")
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _train_cpu_minutes(g: pd.DataFrame) -> float | None:
    """The training CPU minutes of a cell's checkpoints, summed over its training seeds (each seed's checkpoint
    once), or None when a row does not say (rows of experts, and rows logged before the checkpoints' cost was)."""
    cost = g.dropna(subset=["train_seed"])
    if cost.empty or cost["train_cpu_s"].isna().any():
        return None
    return float(cost.groupby("train_seed")["train_cpu_s"].max().sum()) / 60


def _train_steps(g: pd.DataFrame) -> list[int]:
    """The training steps of a cell's checkpoints, one per distinct value (a cell whose training seeds trained
    for different lengths shows each), empty for rows without a checkpoint."""
    return sorted({int(s) for s in g["train_steps"].dropna()})


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """One row per cell (task, scenario, method, tier): episodes, success with its Wilson interval, the
    fraction reaching each subtask in order (``reached`` = P(subtasks_completed >= k), k = 1..K), the fraction with
    no subtask done, mean steps, mean ms per step per component, and the cell's cost: the training CPU minutes of
    its checkpoints (`_train_cpu_minutes`), their training steps (`_train_steps`) and the evaluation's minutes
    (the episodes' wall time)."""
    out = []
    for cell, g in df.groupby(list(CELL_KEYS), sort=True):
        n, k = len(g), int(g["success"].sum())
        lo, hi = wilson(k, n)
        per_seed = [[int(s), int(h["success"].sum()), len(h)]  # [training seed, successes, episodes]
                    for s, h in g.dropna(subset=["train_seed"]).groupby("train_seed", sort=True)]
        num = int(g["num_subtasks"].max())
        done = g["subtasks_completed"].to_numpy()
        reached = [float((done >= j).mean()) for j in range(1, num + 1)]
        reached_ci = [wilson(int((done >= j).sum()), n) for j in range(1, num + 1)]
        out.append({**dict(zip(CELL_KEYS, cell, strict=True)), "episodes": n, "successes": k, "success_rate": k / n,
                    "ci_low": lo, "ci_high": hi, "subtask_names": list(g["subtask_names"].iloc[0]),
                    "reached": reached, "reached_ci": reached_ci, "none_done": float((done == 0).mean()),
                    "failed_perception": int((g["failure"] == "perception").sum()),
                    "failed_policy": int((g["failure"] == "policy").sum()),
                    "failed_unattributed": int((~g["success"].astype(bool) & g["failure"].isna()).sum()),
                    "failed_nothing_held": int(sum(1 for ok, h in zip(g["success"], g["grasped"], strict=True)
                                                   if not ok and h is not None and len(h) == 0)),
                    "failed_grasp_logged": int(sum(1 for ok, h in zip(g["success"], g["grasped"], strict=True)
                                                   if not ok and h is not None)),
                    "failed_sim_unstable": int(g["sim_unstable"].fillna(False).sum()),
                    "audited_successes": int((g["success"].astype(bool) & g["perception_fault"].notna()).sum()),
                    "successes_with_fault": int((g["success"].astype(bool)
                                                 & g["perception_fault"].fillna(False)).sum()),
                    "mean_steps": float(g["steps"].mean()), "env_ms": float(g["env_ms"].mean()),
                    "perception_ms": float(g["perception_ms"].mean()), "policy_ms": float(g["policy_ms"].mean()),
                    **{c: (float(g[c].mean()) if g[c].notna().any() else None) for c in STAGE_COLUMNS},
                    "train_seeds": [s for s, _, _ in per_seed], "seed_success": per_seed,
                    "seed_range": (int(g["seed"].min()), int(g["seed"].max())),
                    "train_steps": _train_steps(g), "train_cpu_minutes": _train_cpu_minutes(g),
                    "eval_minutes": float(g["wall_s"].sum()) / 60, "recipe": worst(g["recipe"]),
                    "commits": sorted(set(g["git_commit"])), "commands": sorted(set(g["command"].dropna()))})
    return pd.DataFrame(out)


__all__ = ["CELL_KEYS", "COLUMNS", "ResultsLog", "config_hash", "current_rows", "episode_key", "provenance",
           "read_rows", "scenario_of", "summarize", "task_name", "to_frame", "wilson", "write_tables"]
