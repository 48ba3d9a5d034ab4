"""The stages of a learned-method cell: collect -> graph features -> train -> evaluate (torch via sg_bench.agents).

Outputs, each detected by the stage's ``done``:

    <root>/data/<tier>/<task>/<scenario>/                 demos (zarr store), shared by every method and seed
    <root>/data/<tier>/<task>/<scenario>.features-<kind>.json  marker: the agents' replay cache is complete
    <root>/<tier>/<task>/<scenario>/<method>/seed<k>/train-<hash>/  the agent run, keyed by its resolved config
                                                          (``snapshots/step_<steps>.pt`` = done)
    results log rows                                      evaluation (per episode, resumable)

The demo store holds camera observations (``rgbd``); the features stage runs the offline graph pass over it
once (`sg_bench.data.graph_cache.build_graph_cache`, shared by every graph method: the modes are derived at load)
or, for the privileged-state method, lets the agents' `TrainingData` rebuild the state; training cells then only
read the cache.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from sg_bench.agents import Agent, make_config, train
from sg_bench.agents.config import AgentConfig, config_to_dict
from sg_bench.agents.dataset import TrainingData, graph_wrapper_kwargs, store_fingerprint, with_budget
from sg_bench.agents.presets import with_task
from sg_bench.bench.evaluate import EvalConfig, eval_seeds, evaluate
from sg_bench.bench.grid import Cell
from sg_bench.bench.results import config_hash
from sg_bench.bench.sweep import SweepContext, evaluation_done
from sg_bench.data.collect import collect, default_episodes
from sg_bench.data.graph_cache import SceneGraphConfig, build_graph_cache
from sg_bench.data.store import EpisodeStore
from sg_bench.errors import ConfigError
from sg_bench.tiers import get_tier


def file_sha256(path: str | Path) -> str:
    """The first 16 hex digits of the SHA-256 of a file's bytes (a checkpoint's identity, wherever it lies)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def data_dir(cell: Cell, ctx: SweepContext) -> Path:
    return Path(ctx.root) / "data" / cell.tier / cell.task / cell.scenario.replace("=", "")


def demos_for(cell: Cell) -> int:
    from_tier = get_tier(cell.tier).demos
    return from_tier if from_tier is not None else default_episodes(cell.env_id)


def short_context_cell(cell: Cell) -> Cell:
    """PTP's source of its frozen encoder: the `rgb` cell of the same task, scenario, tier and seed."""
    return replace(cell, method="rgb")


def agent_config(cell: Cell, ctx: SweepContext | None = None):
    """The cell's resolved agent config: the preset at the cell's tier with the tier's rules for the cell's task
    (`with_task`), its training budget resolved for the cell's demo store once it is collected (`with_budget`).
    PTP below the paper tier freezes the short-context encoder of its `rgb` cell (that cell's final snapshot,
    under `ctx`'s root), as `sg-bench train --frozen-from` does by hand."""
    cfg = with_task(make_config(cell.method, cell.tier, seed=cell.seed), cell.env_id)
    cfg = with_budget(cfg, data_dir(cell, ctx or SweepContext()))
    if cfg.diffusion.n_past_actions and not cfg.encoder.frozen_from and cell.tier != "paper":
        src = final_snapshot(short_context_cell(cell), ctx or SweepContext())
        cfg = replace(cfg, encoder=replace(cfg.encoder, frozen_from=str(src)))
    return cfg


def train_dir(cell: Cell, ctx: SweepContext, cfg: AgentConfig | None = None) -> Path:
    """The cell's agent run, keyed by its resolved config (`cfg`, else `agent_config`): a changed recipe trains a
    new run beside the old one."""
    cfg = cfg or agent_config(cell, ctx)
    return ctx.cell_dir(cell) / f"train-{config_hash(config_to_dict(cfg))[:10]}"


def final_snapshot(cell: Cell, ctx: SweepContext, cfg: AgentConfig | None = None) -> Path:
    """The cell's last snapshot (of its resolved config `cfg`, else `agent_config`)."""
    cfg = cfg or agent_config(cell, ctx)
    return train_dir(cell, ctx, cfg) / "snapshots" / f"step_{cfg.train.steps:07d}.pt"


def _last_row(path: Path) -> dict[str, str] | None:
    """The last complete row of a CSV with a header (None: no file or no row yet)."""
    if not path.exists():
        return None
    lines = path.read_text().splitlines()
    if len(lines) < 2:
        return None
    header = lines[0].split(",")
    for line in reversed(lines[1:]):
        values = line.split(",")
        if len(values) == len(header):
            return dict(zip(header, values, strict=True))
    return None


@dataclass(frozen=True)
class Collect:
    name: str = "collect"

    def applies(self, cell: Cell) -> bool:
        return not cell.is_expert

    def done(self, cell: Cell, ctx: SweepContext) -> bool:
        path = data_dir(cell, ctx)
        # The count of complete episodes only: `summary()` walks every file of the store (seconds per call).
        return path.exists() and len(EpisodeStore(path).episodes()) >= demos_for(cell)

    def progress(self, cell: Cell, ctx: SweepContext) -> str:
        path = data_dir(cell, ctx)
        n = len(EpisodeStore(path).episodes()) if (path / "zarr.json").exists() else 0
        return f"{n}/{demos_for(cell)} demos"

    def run(self, cell: Cell, ctx: SweepContext) -> None:
        # Seeds are tried in order and each is rolled out the same on any worker: the worker count changes speed only.
        collect(cell.env_id, demos_for(cell), data_dir(cell, ctx), seed=0, workers=ctx.workers(),
                env_kwargs=cell.kwargs, image_size=get_tier(cell.tier).image_size, progress=False)


@dataclass(frozen=True)
class GraphFeatures:
    """Build the agents' replay cache (graph arrays, or privileged state) once per store and kind."""

    name: str = "features"

    def applies(self, cell: Cell) -> bool:
        return not cell.is_expert

    @staticmethod
    def kind(cell: Cell) -> str:
        cfg = agent_config(cell)
        return "graph" if cfg.obs.scene_graph else ("state" if "state" in cfg.obs.lowdim_keys else "none")

    def marker(self, cell: Cell, ctx: SweepContext) -> Path:
        path = data_dir(cell, ctx)
        return path.with_name(f"{path.name}.features-{self.kind(cell)}.json")

    def done(self, cell: Cell, ctx: SweepContext) -> bool:
        if self.kind(cell) == "none":
            return True
        marker = self.marker(cell, ctx)
        if not marker.exists():
            return False
        store = EpisodeStore(data_dir(cell, ctx))
        return json.loads(marker.read_text()).get("fingerprint") == store_fingerprint(store, store.episodes())

    def run(self, cell: Cell, ctx: SweepContext) -> None:
        cfg, path = agent_config(cell, ctx), data_dir(cell, ctx)
        if self.kind(cell) == "graph":  # the offline graph pass; every graph mode is derived from it at load
            graph = SceneGraphConfig(**graph_wrapper_kwargs(cfg))
            episodes = build_graph_cache(path, graph, workers=ctx.workers())["episodes"]
        else:
            episodes = len(TrainingData(path, cfg).names)
        store = EpisodeStore(path)
        self.marker(cell, ctx).write_text(json.dumps(
            {"fingerprint": store_fingerprint(store, store.episodes()), "kind": self.kind(cell), "episodes": episodes}))


def _frozen_encoder_missing(cfg) -> bool:
    """A PTP recipe whose frozen encoder (an rgb run's final snapshot) is not on this machine."""
    src = cfg.encoder.frozen_from
    return bool(src) and src != "init" and not Path(src).exists()


def _train_progress(cell: Cell, ctx: SweepContext) -> str:
    cfg = agent_config(cell, ctx)
    out, steps = train_dir(cell, ctx, cfg), cfg.train.steps
    loss, evals = _last_row(out / "loss.csv"), _last_row(out / "evals.csv")
    text = f"step {int(loss['step']) if loss else 0}/{steps}"
    if loss:
        text += f", {float(loss['minutes']):.0f} min"
    if evals:
        text += f"; in-training success {float(evals['success_rate']):.0%} at step {int(evals['step'])}"
    return text


@dataclass(frozen=True)
class Train:
    """Trains on ``ctx.workers()`` torch threads (``--cpus-per-cell``; 1 by default, so two cells share two cores)."""

    name: str = "train"

    def applies(self, cell: Cell) -> bool:
        return not cell.is_expert

    def done(self, cell: Cell, ctx: SweepContext) -> bool:
        return final_snapshot(cell, ctx).exists()

    def progress(self, cell: Cell, ctx: SweepContext) -> str:
        """Steps done of the recipe's, minutes so far, and the latest in-training evaluation (from the run's
        ``loss.csv`` and ``evals.csv``; a half-written last line is skipped). While a PTP cell trains its rgb run
        again for the encoder (see `run`), that run's."""
        if _frozen_encoder_missing(agent_config(cell, ctx)):
            rgb = short_context_cell(cell)
            return f"{rgb.method} run again for its encoder, {_train_progress(rgb, ctx)}"
        return _train_progress(cell, ctx)

    def run(self, cell: Cell, ctx: SweepContext) -> None:
        cfg = agent_config(cell, ctx)
        if _frozen_encoder_missing(cfg):
            rgb = short_context_cell(cell)
            if not recipe_logged(rgb, ctx):
                raise ConfigError(f"{cell.name} freezes the encoder of {rgb.name}, which has no final snapshot "
                                  f"({cfg.encoder.frozen_from}) yet: sweep that cell first (--methods rgb), then rerun")
            # Its results are logged but its run stayed on another machine (runs/ is not committed): train that
            # run again (resumable, as any) with its recipe on its store, for its weights only: neither its in-training
            # nor its final evaluation again (its committed curve stays the logged run's). Bit for bit the logged
            # weights only on the torch threads and build they were trained on (rows do not record them).
            print(f"{cell.name}: training {rgb.name}'s run again for its encoder ({train_dir(rgb, ctx)}; its "
                  "results are logged)", flush=True)
            train(agent_config(rgb, ctx), data_dir(rgb, ctx), train_dir(rgb, ctx), threads=ctx.workers(),
                  evaluations=False, progress=False)
        train(cfg, data_dir(cell, ctx), train_dir(cell, ctx), threads=ctx.workers(), progress=False)


def checkpoint_eval(path: str | Path, env_id: str | None = None, env_kwargs: dict | None = None,
                    threads: int = 1, inference: list[str] | tuple[str, ...] = ()) -> tuple[Agent, EvalConfig]:
    """The agent a checkpoint holds and the evaluation config of its env stack (method, tier and graph mode from
    its resolved config; env, kwargs and image size from its training dataset unless given). `inference`
    overrides inference-time fields (`DiffusionAgent.with_inference`); the rows' agent config records them."""
    torch.set_num_threads(threads)
    agent = Agent.from_checkpoint(path)
    if inference:
        agent.with_inference(inference)
    cfg, ds = agent.cfg, dict(agent.dataset or {})
    trained_on = ds.get("env_id")
    if env_id is not None and trained_on is not None and env_id != trained_on:
        raise ConfigError(f"{path} was trained on {trained_on}, not {env_id}; pass --env {trained_on}")
    env_id = env_id or trained_on
    if env_id is None:
        raise ConfigError(f"{path} names no training env: pass --env")
    kwargs = dict(env_kwargs if env_kwargs is not None else ds.get("env_kwargs") or {})
    frame = cfg.obs.state_frame
    if frame != "world":  # the env gives the state in the agent's frame; the scenario stays the task's
        given = kwargs.pop("state_frame", frame)
        if given != frame:
            raise ConfigError(f"{path} reads its state in the {frame!r} frame (obs.state_frame), not "
                              f"state_frame={given!r}: drop that env kwarg")
    return agent, EvalConfig(
        env_id, kwargs, method=cfg.method, tier=cfg.tier, obs_mode=cfg.obs.obs_mode, state_frame=frame,
        image_size=int(ds.get("image_size") or get_tier(cfg.tier).image_size),
        graph_kwargs=graph_wrapper_kwargs(cfg) if cfg.obs.scene_graph else None, train_seed=cfg.train.seed,
        policy={"checkpoint": str(path), "checkpoint_sha256": file_sha256(path),
                "checkpoint_step": agent.checkpoint_step, "checkpoint_cpu_s": agent.checkpoint_cpu_s,
                "dataset_fingerprint": ds.get("fingerprint"), "train_windows": ds.get("train_windows"),
                "agent_config": config_to_dict(cfg)})


@dataclass(frozen=True)
class CheckpointPolicy:
    """``env -> agent`` of a checkpoint, as `evaluate(workers=N)` needs it: it pickles, and each worker process
    loads its own copy on `threads` torch threads (with the same inference overrides as `checkpoint_eval`)."""

    path: str
    inference: tuple[str, ...] = ()
    threads: int = 1

    def __call__(self, env) -> Agent:
        return checkpoint_eval(self.path, threads=self.threads, inference=self.inference)[0]


def checkpoint_factory(path: str | Path, agent: Agent, workers: int, inference: tuple[str, ...] = ()):
    """`evaluate`'s policy factory for the checkpoint at `path`: `agent` (already loaded from it) in this process,
    or a `CheckpointPolicy` that each of `workers > 1` processes loads for itself."""
    if workers > 1:
        return CheckpointPolicy(str(path), tuple(inference))
    return lambda env: agent


def recipe_logged(cell: Cell, ctx: SweepContext) -> bool:
    """Whether one evaluated configuration in the results log covers every evaluation seed of `cell` with the
    cell's recipe: the same final-snapshot path and resolved agent config, whichever collection of the demo
    store it was trained on (a store collected again can have another fingerprint: the quick FeedGiraffe store
    collected on two machines did). A sweep on a fresh clone so skips the cells whose results are committed."""
    want = set(eval_seeds(ctx.episodes_for(cell)))
    return any(want <= seeds for seeds in _recipe_seeds(cell, ctx).values())


def recipe_episodes(cell: Cell, ctx: SweepContext) -> int:
    """How many of `cell`'s evaluation seeds one evaluated configuration in the results log covers with the cell's
    recipe (as `recipe_logged` matches rows): the status table's count, beside the rows of earlier recipes."""
    want = set(eval_seeds(ctx.episodes_for(cell)))
    return max((len(want & seeds) for seeds in _recipe_seeds(cell, ctx).values()), default=0)


def _evaluated_as(row: dict) -> tuple | None:
    """What a results row was evaluated as: env, its kwargs, method, tier, training seed and checkpoint."""
    policy = (row.get("config") or {}).get("policy") or {}
    return (row.get("env_id"), json.dumps(row.get("env_kwargs"), sort_keys=True), row.get("method"), row.get("tier"),
            row.get("train_seed"), policy.get("checkpoint"))


def _recipe_seeds(cell: Cell, ctx: SweepContext) -> dict[str, set[int]]:
    """The evaluation seeds logged for `cell` with its final snapshot's path and resolved agent config, per
    evaluation config hash."""
    cfg = agent_config(cell, ctx)
    want = (cell.env_id, json.dumps(cell.kwargs, sort_keys=True), cell.method, cell.tier, cell.seed,
            str(final_snapshot(cell, ctx, cfg)))
    want_cfg = config_hash(config_to_dict(cfg))
    seeds_by_hash: dict[str, set[int]] = {}
    for r in ctx.log().grouped(_evaluated_as).get(want, []):
        if config_hash(r["config"]["policy"].get("agent_config") or {}) == want_cfg:
            seeds_by_hash.setdefault(r.get("config_hash"), set()).add(r.get("seed"))
    return seeds_by_hash


@dataclass(frozen=True)
class CheckpointEvaluate:
    name: str = "evaluate"

    def applies(self, cell: Cell) -> bool:
        return not cell.is_expert

    def config(self, cell: Cell, ctx: SweepContext, snapshot: Path | None = None) -> tuple[Agent, EvalConfig]:
        snapshot = final_snapshot(cell, ctx) if snapshot is None else snapshot
        return checkpoint_eval(snapshot, cell.env_id, cell.kwargs, threads=ctx.workers())

    def logged(self, cell: Cell, ctx: SweepContext) -> int:
        """The cell's evaluation seeds logged with its current recipe (`recipe_episodes`), for the status table."""
        return recipe_episodes(cell, ctx)

    def done(self, cell: Cell, ctx: SweepContext) -> bool:
        """The final snapshot's evaluation is logged; or, where the snapshot is not on this machine (results
        committed from another), the log holds every evaluation seed of the cell's recipe (`recipe_logged`)."""
        snapshot = final_snapshot(cell, ctx)
        if not snapshot.exists():
            return recipe_logged(cell, ctx)
        return evaluation_done(self.config(cell, ctx, snapshot)[1], ctx, ctx.episodes_for(cell))

    def run(self, cell: Cell, ctx: SweepContext) -> None:
        """On ``ctx.workers()`` processes of one torch thread each when the cell has more than one CPU (the env
        steps on one core, so processes beat threads); the rows are the same either way but for their timings."""
        snapshot = final_snapshot(cell, ctx)
        agent, cfg = self.config(cell, ctx, snapshot)
        workers = ctx.workers()
        factory = checkpoint_factory(snapshot, agent, workers)
        evaluate(factory, cell.env_id, ctx.episodes_for(cell), config=cfg, log=ctx.log(), videos=ctx.videos,
                 video_dir=ctx.cell_dir(cell) / "videos", command=ctx.command, workers=workers)


LEARNED_STAGES = (Collect(), GraphFeatures(), Train(), CheckpointEvaluate())

__all__ = ["CheckpointEvaluate", "CheckpointPolicy", "Collect", "GraphFeatures", "LEARNED_STAGES", "Train",
           "checkpoint_eval", "checkpoint_factory", "recipe_logged"]
