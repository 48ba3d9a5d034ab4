"""Resumable sweeps over the benchmark grid: each cell (task, scenario, method, tier, seed) runs its stages.

A stage has ``applies(cell)``, ``done(cell, ctx)`` (detected from its outputs alone) and ``run(cell, ctx)``;
a cell runs, in order, every stage that applies and is not done, so a rerun after a kill at any point redoes
only what had not finished (the evaluate stage resumes per episode, through the results log). The stages of a
learned cell are collect -> graph features -> train -> evaluate (`sg_bench.bench.learned`); an expert-reference
cell has only evaluate (`ExpertEvaluate`). Stages are plain objects, so a caller can pass its own.

Runners: `run_in_process` (default, one cell after another, with a tqdm bar) and
`sg_bench.bench.ray_runner.run_on_ray` (each cell a Ray task with its CPU count, retried when a worker dies).
Both return one `CellOutcome` per cell; `cell_table` is the progress view.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from tqdm import tqdm

from sg_bench.bench.evaluate import EvalConfig, eval_seeds, evaluate, expert_factory, expert_policy
from sg_bench.bench.grid import Cell
from sg_bench.bench.results import ResultsLog, episode_key
from sg_bench.errors import ConfigError
from sg_bench.tiers import get_tier

# Evaluation episodes per cell by tier (a sweep's --episodes overrides).


@dataclass(frozen=True)
class SweepContext:
    """Where a sweep keeps its outputs, and what every cell shares."""

    root: str = "runs/sweep"
    """Cell working folders (demos, features, checkpoints, state files) live under here."""
    results: str = "leaderboard/results.jsonl"
    """The results log every evaluate stage appends to."""
    episodes: int | None = None
    """Evaluation episodes per cell (None: the ``eval_episodes`` of the cell's tier)."""
    videos: int = 0
    """Videos of the first episodes of each cell (under ``<root>/<cell>/videos``)."""
    command: str | None = None
    """The command line recorded in every row."""
    expert_obs_mode: str = "state"
    """Expert references run without rendering (their actions do not read camera images)."""
    cpus_per_cell: float = 1.0
    """CPUs a cell may use: Ray reserves them per cell; collection and the graph pass run this many processes,
    training and evaluation this many torch threads."""

    def workers(self) -> int:
        """Processes of a cell's collection and graph pass, torch threads of its training and evaluation (at least
        one)."""
        return max(1, int(self.cpus_per_cell))

    def episodes_for(self, cell: Cell) -> int:
        return self.episodes or get_tier(cell.tier).eval_episodes

    def cell_dir(self, cell: Cell) -> Path:
        return Path(self.root) / cell.name

    def log(self) -> ResultsLog:
        return ResultsLog(self.results)


class Stage(Protocol):
    name: str

    def applies(self, cell: Cell) -> bool: ...

    def done(self, cell: Cell, ctx: SweepContext) -> bool: ...

    def run(self, cell: Cell, ctx: SweepContext) -> None: ...

    # Optional: ``progress(cell, ctx) -> str | None``, how far a running stage has got (the progress view's "now").


def evaluation_done(cfg: EvalConfig, ctx: SweepContext, episodes: int) -> bool:
    """Whether the results log holds every evaluation seed of `cfg`."""
    done = ctx.log().done()
    base = {"env_id": cfg.env_id, "env_kwargs": cfg.env_kwargs, "method": cfg.method, "tier": cfg.tier,
            "train_seed": cfg.train_seed, "config_hash": cfg.hash}
    return all(episode_key({**base, "seed": s}) in done for s in eval_seeds(episodes))


@dataclass(frozen=True)
class ExpertEvaluate:
    """Evaluate the scripted expert at the cell's knowledge level (``expert_<knowledge>``): a reference row."""

    name: str = "evaluate"

    def applies(self, cell: Cell) -> bool:
        return cell.is_expert

    def config(self, cell: Cell, ctx: SweepContext) -> EvalConfig:
        knowledge = cell.method.removeprefix("expert_")
        return EvalConfig(cell.env_id, cell.kwargs, method=cell.method, tier=cell.tier, obs_mode=ctx.expert_obs_mode,
                          policy=expert_policy(cell.env_id, knowledge))

    def done(self, cell: Cell, ctx: SweepContext) -> bool:
        return evaluation_done(self.config(cell, ctx), ctx, ctx.episodes_for(cell))

    def run(self, cell: Cell, ctx: SweepContext) -> None:
        cfg = self.config(cell, ctx)
        evaluate(expert_factory(cfg.policy["knowledge"]), cell.env_id, ctx.episodes_for(cell), config=cfg,
                 log=ctx.log(), videos=ctx.videos, video_dir=ctx.cell_dir(cell) / "videos", command=ctx.command)


EXPERT_STAGES: tuple[Stage, ...] = (ExpertEvaluate(),)


@dataclass
class CellOutcome:
    cell: Cell
    status: str
    """``done`` (every stage finished), ``failed`` (a stage raised: see `error`)."""
    ran: list[str] = field(default_factory=list)
    """Stages run now (the others were done already or do not apply)."""
    skipped: list[str] = field(default_factory=list)
    error: str | None = None
    seconds: float = 0.0


def _write_state(ctx: SweepContext, cell: Cell, state: dict[str, Any]) -> None:
    path = ctx.cell_dir(cell) / "state.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    state = {**state, "results": _results_id(ctx)}  # the log this folder's rows go to (`results_conflict`)
    tmp.write_text(json.dumps(state, sort_keys=True, indent=1))
    os.replace(tmp, path)


def read_state(ctx: SweepContext, cell: Cell) -> dict[str, Any] | None:
    path = ctx.cell_dir(cell) / "state.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _results_id(ctx: SweepContext) -> str:
    return str(Path(ctx.results).resolve())


def results_conflict(cell: Cell, ctx: SweepContext) -> str | None:
    """Why `cell`'s folder under ``ctx.root`` must not be used with ``ctx.results``, or None where it may.

    A cell folder belongs to the results log its rows went to (recorded in its ``state.json``). A rerun of the
    cell into another log (a diagnostic) would otherwise retrain or re-evaluate in the folder whose checkpoints
    and in-training curve the committed rows describe, and replace them."""
    owner = (read_state(ctx, cell) or {}).get("results")
    if owner is None or owner == _results_id(ctx):
        return None
    return (f"{ctx.cell_dir(cell)} holds the run whose results went to {owner}, not to {_results_id(ctx)}: a rerun "
            f"into another results log needs its own run folders (pass --root runs/diag/NAME), so the committed "
            f"cell's checkpoints and curve stay as they are; if that log was moved, delete "
            f"{ctx.cell_dir(cell)}/state.json")


def check_results_owner(cells: Sequence[Cell], ctx: SweepContext) -> None:
    """Raise `ConfigError` naming every cell whose folder belongs to another results log (`results_conflict`)."""
    problems = [p for p in (results_conflict(c, ctx) for c in cells) if p]
    if problems:
        raise ConfigError(f"{len(problems)} cell folder(s) belong to another results log; nothing was run:\n"
                          + "\n".join(problems))


def run_cell(cell: Cell, ctx: SweepContext, stages: Sequence[Stage],
             on_stage: Callable[[Cell, Stage], None] | None = None) -> CellOutcome:
    """Run every stage of `stages` that applies to `cell` and is not done yet; a failing stage stops the cell
    (its error is in the outcome and the cell's ``state.json``; later stages need its outputs). A cell whose
    last stage is done is done as a whole (its results are logged), even where earlier outputs are gone, and so is
    one whose last stage turns out done once an earlier stage ran (a demo store collected again on a fresh clone
    resolves the training budget, and with it the recipe, of the results committed for it).
    `on_stage(cell, stage)` is called as each stage starts (a progress line)."""
    t0 = time.perf_counter()
    out = CellOutcome(cell, "done")
    if conflict := results_conflict(cell, ctx):  # the folder's state is left as it is
        out.status, out.error = "failed", conflict
        return out
    todo = [s for s in stages if s.applies(cell)]
    if not todo:
        raise ConfigError(f"no stage applies to {cell.name}: pass the stages for "
                          f"{'expert' if cell.is_expert else 'learned'} cells (sg_bench.bench.learned.LEARNED_STAGES "
                          "for learned methods)")
    if todo[-1].done(cell, ctx):  # the last stage's outputs are the cell's result: nothing before it is needed
        out.skipped, todo = [s.name for s in todo], []
    for k, stage in enumerate(todo):
        if k and todo[-1].done(cell, ctx):  # what a stage made (a store collected again) can resolve the recipe
            out.skipped += [s.name for s in todo[k:]]  # whose result is logged already
            break
        if stage.done(cell, ctx):
            out.skipped.append(stage.name)
            continue
        _write_state(ctx, cell, {"cell": cell.name, "status": "running", "stage": stage.name, "pid": os.getpid(),
                                 "ran": out.ran, "skipped": out.skipped})
        if on_stage is not None:
            on_stage(cell, stage)
        try:
            stage.run(cell, ctx)
        except Exception as exc:  # noqa: BLE001  (the sweep goes on; the cell's state says what failed)
            out.status, out.error = "failed", f"{stage.name}: {type(exc).__name__}: {exc}"
            _write_state(ctx, cell, {"cell": cell.name, "status": "failed", "stage": stage.name, "error": out.error,
                                     "traceback": traceback.format_exc(), "ran": out.ran, "skipped": out.skipped})
            break
        if not stage.done(cell, ctx):
            out.status, out.error = "failed", f"{stage.name} ran but its outputs are not complete"
            break
        out.ran.append(stage.name)
    out.seconds = round(time.perf_counter() - t0, 2)
    if out.status == "done":
        _write_state(ctx, cell, {"cell": cell.name, "status": "done", "ran": out.ran, "skipped": out.skipped,
                                 "seconds": out.seconds})
    return out


def stages_for(cell: Cell, expert: Sequence[Stage], learned: Sequence[Stage] | None) -> Sequence[Stage]:
    if cell.is_expert:
        return expert
    if learned is None:
        raise ConfigError(f"{cell.method} is a learned method: its cells need the learned stages (collect, features, "
                         f"train, evaluate from sg_bench.bench.learned); run experts only with --methods experts")
    return learned


# What each stage does, for the progress lines of an in-process sweep.
STAGE_DOING = {"collect": "the scripted expert records demos", "features": "the scene-graph pass over the demos, "
               "once per store", "train": "training the agent", "evaluate": "evaluation episodes on seeds 100000+"}


def run_in_process(cells: Sequence[Cell], ctx: SweepContext, stages: Callable[[Cell], Sequence[Stage]],
                   progress: bool = True) -> list[CellOutcome]:
    """Each cell in turn, in this process (none runs where a cell's folder belongs to another results log)."""
    check_results_owner(cells, ctx)
    outcomes = []
    bar = tqdm(cells, desc="sweep", unit="cell", disable=not progress)

    def started(cell: Cell, stage: Stage) -> None:
        bar.write(f"{cell.name}: {stage.name} ({STAGE_DOING.get(stage.name, stage.name)})")

    for cell in bar:
        bar.set_postfix_str(cell.name)
        outcomes.append(run_cell(cell, ctx, stages(cell), on_stage=started if progress else None))
    return outcomes


def cell_table(cells: Sequence[Cell], ctx: SweepContext, stages: Callable[[Cell], Sequence[Stage]]) -> str:
    """The progress view: one line per cell with its state (done: its last stage's outputs are there; running /
    stopped: a state file of a live / dead process; failed, with the error; earlier: rows in the log, none of the
    cell's current recipe, so it runs again; partial: some outputs; pending; foreign: the folder belongs to another
    results log, with the reason), the stages done and the episodes logged for it: those of its current recipe
    where the last stage can say (a ``logged(cell, ctx)`` method), with the count of the cell's other rows (earlier
    recipes, other trainings) beside them."""
    rows = ctx.log().rows()
    lines = [f"{'cell':58s} {'state':9s} {'stages done':34s} episodes"]
    for cell in cells:
        names = []
        try:
            applicable = [s for s in stages(cell) if s.applies(cell)]
            names = [s.name for s in applicable if s.done(cell, ctx)]
            complete = bool(applicable) and applicable[-1].name in names
        except ValueError:
            applicable, complete = [], False
        state = read_state(ctx, cell) or {}
        n = sum(1 for r in rows if r.get("env_id") == cell.env_id and r.get("env_kwargs") == cell.kwargs
                and r.get("method") == cell.method and r.get("tier") == cell.tier
                and r.get("train_seed") in (None if cell.is_expert else cell.seed,))
        logged = getattr(applicable[-1], "logged", None) if applicable else None
        try:
            current = logged(cell, ctx) if logged else n
        except ValueError:  # its recipe cannot be resolved yet: count every row
            current = n
        if complete:
            status = "done"
        elif state.get("status") == "running":  # a state file's "done" may be for fewer episodes than asked now
            status = "running" if _alive(state.get("pid")) else "stopped"
        elif state.get("status") == "failed":
            status = "failed"
        elif n and not current:
            status = "earlier"
        else:
            status = "partial" if (n or names) else "pending"
        if conflict := results_conflict(cell, ctx):  # a sweep with these paths would refuse the cell
            status, state = "foreign", {"error": conflict}
        episodes = f"{current}/{ctx.episodes_for(cell)}" + (f" (+{n - current} other rows)" if n > current else "")
        line = f"{cell.name:58s} {status:9s} {','.join(names) or '-':34s} {episodes}"
        if status in ("failed", "foreign") and state.get("error"):
            line += f"  {state['error']}"
        elif status in ("running", "stopped"):
            line += _stage_progress(applicable, state.get("stage"), cell, ctx)
        lines.append(line)
    return "\n".join(lines)


def _stage_progress(stages: Sequence[Stage], name: str | None, cell: Cell, ctx: SweepContext) -> str:
    """``  now: <stage> <how far>`` for the stage a running (or stopped) cell is in, where the stage can say."""
    stage = next((s for s in stages if s.name == name), None)
    if stage is None:
        return ""
    how = getattr(stage, "progress", None)
    try:
        detail = how(cell, ctx) if how else None
    except (OSError, ValueError):  # outputs being written as we read: say only the stage
        detail = None
    return f"  now: {name}" + (f" {detail}" if detail else "")


def _alive(pid) -> bool:
    if not isinstance(pid, int):
        return False
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True


def outcome_dict(o: CellOutcome) -> dict[str, Any]:
    d = asdict(o)
    d["cell"] = o.cell.name
    return d


__all__ = ["CellOutcome", "EXPERT_STAGES", "ExpertEvaluate", "Stage", "SweepContext", "cell_table",
           "check_results_owner", "evaluation_done", "read_state", "results_conflict", "run_cell", "run_in_process",
           "stages_for"]
