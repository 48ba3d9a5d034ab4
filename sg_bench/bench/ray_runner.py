"""Run sweep cells as Ray tasks (``pip install -e ".[ray]"``).

Each cell is one task reserving ``ctx.cpus_per_cell`` CPUs; a task whose worker process dies (killed, out of
memory, node lost) is retried up to `max_retries` times, and since every stage detects its own outputs the retry
continues where the dead worker stopped. Workers write their results to the shared results log as each episode
ends (one locked line per row), so nothing waits for the driver. Exceptions raised by a stage are not retried:
`run_cell` turns them into a failed `CellOutcome`.

The driver resolves the sweep's root and results log to absolute paths before it submits a task, so every
worker writes to, and checks a cell folder's owner (`check_results_owner`) against, the same paths whatever its
working directory. On a multi-node cluster both must therefore lie on a filesystem that every node mounts at
the same path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import ray
from tqdm import tqdm

from sg_bench.bench.grid import Cell
from sg_bench.bench.sweep import CellOutcome, Stage, SweepContext, check_results_owner, run_cell


def connect(address: str | None, num_cpus: int | None = None) -> None:
    """Join the cluster at `address` (``auto``, ``ray://host:port``, ``host:port``), or start a local one with
    `num_cpus` when `address` is ``local`` or None. Does nothing when Ray is already initialised."""
    if ray.is_initialized():
        return
    if address in (None, "local"):
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)


def run_on_ray(cells: Sequence[Cell], ctx: SweepContext, stages: Callable[[Cell], Sequence[Stage]],
               max_retries: int = 2, progress: bool = True) -> list[CellOutcome]:
    """Every cell as a Ray task; returns the outcomes in the order of `cells` (Ray must be initialised:
    `connect`). A cell whose worker died more than `max_retries` times is reported failed."""
    if not ray.is_initialized():
        raise RuntimeError("Ray is not initialised: call sg_bench.bench.ray_runner.connect(address) first")
    ctx = dataclasses.replace(ctx, root=str(Path(ctx.root).resolve()), results=str(Path(ctx.results).resolve()))
    check_results_owner(cells, ctx)
    task = ray.remote(num_cpus=ctx.cpus_per_cell, max_retries=max_retries, retry_exceptions=False)(run_cell)
    refs = {task.remote(cell, ctx, list(stages(cell))): i for i, cell in enumerate(cells)}
    outcomes: list[CellOutcome | None] = [None] * len(cells)
    pending = list(refs)
    bar = tqdm(total=len(cells), desc="sweep (ray)", unit="cell", disable=not progress)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            i = refs[ref]
            try:
                outcomes[i] = ray.get(ref)
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayTaskError,
                    ray.exceptions.NodeDiedError) as exc:
                outcomes[i] = CellOutcome(cells[i], "failed", error=f"ray: {type(exc).__name__}: {exc}"[:500])
            bar.update(1)
            bar.set_postfix_str(f"{cells[i].name}: {outcomes[i].status}")
    bar.close()
    return outcomes


__all__ = ["connect", "run_on_ray"]
