"""Training: `train(cfg, data, out)` fits one agent from an episode store, resumable and deterministic for a seed.

``OUT/`` after a run::

    last.pt               resumable checkpoint: weights, EMA, optimiser, LR schedule, step, wall time, RNG states
    snapshots/step_*.pt   EMA weights every ``checkpoint_every`` steps (evaluate them for success against minutes)
    loss.csv, loss.png    training loss per ``log_every`` steps, validation loss on held-out episodes
    config.json           the resolved config, the dataset and its fingerprint

A rerun with the same ``OUT`` continues from ``last.pt`` (the config and dataset must be the same; a different one
is refused with the reason) up to ``train.steps`` in total. Batches, diffusion noise and augmentation draw from
seeded generators whose states are checkpointed, so an interrupted and resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import csv
import datetime
import json
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from diffusers.optimization import get_cosine_schedule_with_warmup  # noqa: E402
from tqdm import tqdm  # noqa: E402

from sg_bench.agents.checkpoint import (  # noqa: E402
    CheckpointError,
    checkpoint_payload,
    config_of,
    read_checkpoint,
    save_checkpoint,
)
from sg_bench.agents.config import AgentConfig, config_to_dict  # noqa: E402
from sg_bench.agents.dataset import TrainingData  # noqa: E402
from sg_bench.agents.diffusion import DiffusionAgent, make_ema  # noqa: E402
from sg_bench.agents.diffusion.agent import FROZEN_FEATURES  # noqa: E402
from sg_bench.agents.encoders.appearance import prepare_frozen_appearance  # noqa: E402
from sg_bench.agents.evaluate import children_cpu_s, evaluate  # noqa: E402
from sg_bench.data.lock import LOCK_FILES, WriterLock  # noqa: E402
from sg_bench.data.store import EpisodeStore  # noqa: E402
from sg_bench.envs.rollout import VALIDATION_SEED  # noqa: E402
from sg_bench.errors import ConfigError  # noqa: E402
from sg_bench.provenance import provenance  # noqa: E402

CSV_FIELDS = ("step", "minutes", "cpu_minutes", "loss", "lr", "val_loss")
# One row per call that trains: a run's weights depend on the torch threads (and build) of each stretch of steps.
SESSION_FIELDS = ("from_step", "threads", "eval_workers", "torch", "git_commit", "git_dirty", "machine", "started")
EVAL_FIELDS = ("step", "minutes", "cpu_minutes", "episodes", "success_rate", "mean_subtasks", "eval_cpu_minutes",
               "eval_wall_minutes")
# The logs' line endings: loss.csv's are the csv module's default, evals.csv's a bare newline. Resumed runs append
# to these files and committed learning curves are read from them, so every row ends as the ones already there.
LOSS_LINE_END = "\r\n"
EVALS_LINE_END = "\n"
VAL_WINDOWS = 256
APPEARANCE_FILE = "appearance_cnn.pt"
"""The frozen appearance CNN of a run (`EncoderConfig.appearance="frozen"`), in its run folder."""


def _log_session(path: Path, step: int, threads: int, eval_workers: int) -> None:
    """Append this call's row to the run's ``sessions.csv`` (the header first in a new file)."""
    prov = provenance()
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, SESSION_FIELDS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow({"from_step": step, "threads": threads, "eval_workers": eval_workers, "torch": torch.__version__,
                    "git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"], "machine": prov["machine"],
                    "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")})


def build_agent(cfg: AgentConfig, data: TrainingData) -> DiffusionAgent:
    """A fresh agent for `data`; PTP's frozen encoder is loaded from ``encoder.frozen_from``."""
    agent = DiffusionAgent(cfg, data.stats(), {**data.shapes, "action": data.shapes["action"]})
    src = cfg.encoder.frozen_from
    if src and src != "init":
        payload = read_checkpoint(src, env_id=data.env_id)
        enc = {k[len("encoder."):]: v for k, v in payload["model"].items() if k.startswith("encoder.")}
        try:
            agent.encoder.load_state_dict(enc)
        except RuntimeError as exc:
            raise CheckpointError(f"{src}: its encoder does not fit this agent's ({exc}); give a checkpoint of the "
                                  f"short-context method with the same encoder ({cfg.encoder.kind})") from exc
    return agent


def cache_frozen_features(agent: DiffusionAgent, data: TrainingData) -> None:
    """Replace each episode's encoder inputs by the frozen encoder's per-step output (``frozen_features``, (T, F))."""
    used = set(agent.obs_keys)
    for ep in (*data.train_eps, *data.val_eps):
        ep[FROZEN_FEATURES] = agent.frozen_features({k: v for k, v in ep.items() if k in used})
        for k in used:
            del ep[k]


def dataset_info(data: TrainingData) -> dict[str, Any]:
    return {"path": str(data.path), "fingerprint": data.fingerprint, "env_id": data.env_id,
            "env_kwargs": data.env_kwargs, "image_size": data.image_size, "episodes": len(data.names),
            "train_episodes": len(data.train_eps), "val_episodes": len(data.val_eps),
            "train_windows": len(data.window_index("train"))}


def _val_loss(agent: DiffusionAgent, data: TrainingData, rows: np.ndarray) -> float:
    """Mean diffusion loss on held-out windows with fixed noise (the same draw at every evaluation)."""
    if len(rows) == 0:
        return float("nan")
    saved, agent.generator = agent.generator, torch.Generator().manual_seed(12345)
    agent.eval()
    losses = []
    with torch.no_grad():
        for i in range(0, len(rows), 64):
            loss, _ = agent(data.batch(rows[i:i + 64], "val"))
            losses.append(float(loss) * len(rows[i:i + 64]))
    agent.train()
    agent.generator = saved
    return sum(losses) / len(rows)


def _in_training_eval(agent: DiffusionAgent, ema, data: TrainingData, threads: int,
                      snapshot: Path | None = None, workers: int = 1) -> tuple[list[dict], float, float]:
    """Evaluate the EMA weights without disturbing training's RNG streams; returns (records, CPU seconds of this
    process, CPU seconds in all).

    With `snapshot` (the EMA weights of this step on disk) and ``workers > 1`` the episodes run on `workers`
    processes, each loading the snapshot; the CPU seconds in all then count the workers' too (this process's
    own are what training's process-time clock must skip). Otherwise they run here on `threads` torch threads."""
    c0, k0 = time.process_time(), children_cpu_s()
    if snapshot is not None and workers > 1:
        records = evaluate(agent, data.env_id, agent.cfg.train.eval_episodes, VALIDATION_SEED,
                           env_kwargs=data.env_kwargs, image_size=data.image_size, progress=False, workers=workers,
                           checkpoint=snapshot)
        own = time.process_time() - c0
        return records, own, own + children_cpu_s() - k0
    torch_state, noise = torch.get_rng_state(), agent.generator.get_state()
    ema.store(agent.parameters())
    ema.copy_to(agent.parameters())
    try:
        records = evaluate(agent, data.env_id, agent.cfg.train.eval_episodes, VALIDATION_SEED,
                           env_kwargs=data.env_kwargs, image_size=data.image_size, threads=threads, progress=False)
    finally:
        ema.restore(agent.parameters())
        agent.generator = torch.Generator().manual_seed(0)
        agent.generator.set_state(noise)
        torch.set_rng_state(torch_state)
        agent.train()
    own = time.process_time() - c0
    return records, own, own


def plot_losses(csv_path: Path, png_path: Path, title: str = "", ax=None):
    """Training and validation loss against minutes (log scale); returns the axes."""
    rows = list(csv.DictReader(open(csv_path)))
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6, 3.5))
    m = [float(r["cpu_minutes"]) for r in rows]
    ax.plot(m, [float(r["loss"]) for r in rows], color="#0072B2", lw=1, label="train")
    val = [(float(r["cpu_minutes"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    if val:
        ax.plot(*zip(*val, strict=True), "o-", color="#D55E00", ms=3, label="validation (EMA)")
    ax.set(xlabel="training CPU minutes (process time)", ylabel="diffusion loss", yscale="log", title=title)
    ax.legend()
    if own:
        fig.tight_layout()
        fig.savefig(png_path, dpi=100)
        plt.close(fig)
    return ax


def train(cfg: AgentConfig, data_path, out, *, threads: int = 1, eval_workers: int | None = None,
          evaluations: bool = True, max_episodes: int | None = None, progress: bool = True,
          stop_after: int | None = None) -> dict[str, Any]:
    """Train (or resume) `cfg` on the store at `data_path` into `out`; returns a summary.

    `stop_after` ends this call after that many steps (the run stays resumable), for tests and time slices.
    `threads` torch threads train; the in-training evaluations run on `eval_workers` processes (one thread each;
    default: `threads`) when that is above one, the in-process loop on one core being the env's. The processes
    give the in-process records (timings aside), so a run trained on one thread, whose weights depend on the
    thread count, can still evaluate on every core: ``threads=1, eval_workers=2``. ``evaluations=False`` skips
    them (the weights are the same; ``evals.csv`` is left as it is): for a run trained again only for its weights.
    One trainer per run folder: a second one (two sweeps over the same cell, a stray `sg-bench train`) is refused
    at once, naming the holder (the store's writer lock on ``out/.lock``; a killed holder's lock is taken over).
    """
    if eval_workers is not None and eval_workers < 1:
        raise ConfigError(f"eval_workers={eval_workers}: give 1 (in this process) or more worker processes")
    out = Path(out)
    EpisodeStore(data_path)  # a missing or foreign store is refused before anything is written
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lock = WriterLock(out).acquire()
    try:
        return _train(cfg, data_path, out, threads=threads, max_episodes=max_episodes, progress=progress,
                      stop_after=stop_after, eval_workers=threads if eval_workers is None else eval_workers,
                      evaluations=evaluations)
    finally:
        lock.release()
        if created and {p.name for p in out.iterdir()} <= set(LOCK_FILES):  # a run that wrote nothing leaves nothing
            shutil.rmtree(out)


def _train(cfg: AgentConfig, data_path, out: Path, *, threads: int, max_episodes: int | None, progress: bool,
           stop_after: int | None, eval_workers: int, evaluations: bool) -> dict[str, Any]:
    """`train` in the run folder `out`, which it holds the lock of."""
    torch.set_num_threads(threads)
    t = cfg.train
    torch.manual_seed(t.seed)
    data = TrainingData(data_path, cfg, max_episodes=max_episodes, progress=progress)
    run = _Run.start(cfg, data, out, threads=threads, eval_workers=eval_workers, evaluations=evaluations)
    if run.last.exists():
        run.resume(data_path)
    config = {"config": config_to_dict(cfg), "dataset": run.info}
    (out / "config.json").write_text(json.dumps(config, indent=1, default=str))
    if run.step < t.steps:
        _log_session(out / "sessions.csv", run.step, threads, eval_workers)
    index = data.window_index("train")
    val_index = data.window_index("val")
    val_rows = val_index[np.linspace(0, len(val_index) - 1, min(VAL_WINDOWS, len(val_index))).astype(int)] \
        if len(val_index) else val_index
    evaluated = run.trim_logs()

    end = t.steps if stop_after is None else min(t.steps, run.step + stop_after)
    run.bar = tqdm(total=t.steps, initial=run.step, desc=f"{cfg.method}/{cfg.tier}", unit="step",
                   disable=not progress)
    run.agent.train()
    run.start_clocks()
    start_step, start_wall = run.step, run.wall
    if run.eval_every and run.step and run.step % run.eval_every == 0 and run.step not in evaluated:
        run.evaluate_now()  # a run killed during the evaluation after its checkpoint: the evaluation is done now
    run.fit(index, val_rows, end)
    run.bar.close()
    rate = (run.step - start_step) / max(run.wall - start_wall, 1e-9)
    return {"out": str(out), "step": run.step, "minutes": run.wall / 60, "cpu_minutes": run.cpu / 60,
            "steps_per_s": rate, **run.info}


@contextmanager
def _ema_weights(agent: DiffusionAgent, ema):
    """The agent holds its EMA weights inside the block, its training weights again after it."""
    ema.store(agent.parameters())
    ema.copy_to(agent.parameters())
    try:
        yield
    finally:
        ema.restore(agent.parameters())


def _keep_rows(path: Path, fields: tuple[str, ...], step: int, lineterminator: str) -> list[dict[str, str]]:
    """Rewrite the CSV log `path` as its header and its rows up to `step` (a new log when it is missing or `step` is
    0): rows after the checkpoint a run resumes from are redone. Returns the rows kept."""
    kept = []
    if path.exists() and step:
        with open(path, newline="") as f:
            kept = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fields, lineterminator=lineterminator)
        w.writeheader()
        w.writerows(kept)
    return kept


@dataclass(eq=False)
class _Run:
    """A run being trained in the folder `out`: the agent and its optimiser, LR schedule, EMA and generators, the
    step, the clocks, and the logs and checkpoints it writes there.

    `wall` and `cpu` are the run's training seconds (wall clock; this process's CPU time) over every call that
    trained it, measured from the origins `t0` and `c0`; each in-training evaluation moves those forward by its own
    time, so evaluating never counts as training."""

    cfg: AgentConfig
    data: TrainingData
    out: Path
    threads: int
    """Torch threads of training (and of an evaluation in this process)."""
    eval_workers: int
    """Processes of an in-training evaluation; 1: in this process."""
    eval_every: int
    """Steps between in-training evaluations; 0: none in this call."""
    agent: DiffusionAgent
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    ema: Any
    batch_gen: torch.Generator
    """Draws the training batches (the agent's own `generator` draws the diffusion noise)."""
    info: dict[str, Any]
    """The dataset's description (`dataset_info`), stored in config.json and every checkpoint."""
    step: int = 0
    wall: float = 0.0
    cpu: float = 0.0
    eval_cpu: float = 0.0
    """CPU seconds of this call's in-training evaluations, the worker processes' included."""
    t0: float = 0.0
    c0: float = 0.0
    bar: Any = None
    """The progress bar (tqdm) of this call; evaluations write their line through it."""

    @classmethod
    def start(cls, cfg: AgentConfig, data: TrainingData, out: Path, *, threads: int, eval_workers: int,
              evaluations: bool) -> _Run:
        """A new run of `cfg` on `data` at step 0 (the weights drawn from torch's global generator)."""
        t = cfg.train
        agent = build_agent(cfg, data)
        cpu = 0.0
        if cfg.encoder.frozen_from:
            cache_frozen_features(agent, data)
        elif cfg.encoder.appearance == "frozen":  # its pretraining is part of the run's cost
            cpu = prepare_frozen_appearance(agent.encoder, cfg, [*data.train_eps, *data.val_eps],
                                            out / APPEARANCE_FILE)
        agent.generator = torch.Generator().manual_seed(t.seed + 1)
        batch_gen = torch.Generator().manual_seed(t.seed + 2)
        params = [p for p in agent.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(params, lr=t.lr, betas=t.betas, weight_decay=t.weight_decay)
        scheduler = get_cosine_schedule_with_warmup(optimizer, t.warmup_steps, t.steps)
        ema = make_ema(agent)
        return cls(cfg=cfg, data=data, out=out, threads=threads, eval_workers=eval_workers,
                   eval_every=t.eval_every if evaluations else 0, agent=agent, optimizer=optimizer,
                   scheduler=scheduler, ema=ema, batch_gen=batch_gen, info=dataset_info(data), cpu=cpu)

    @property
    def last(self) -> Path:
        return self.out / "last.pt"

    @property
    def loss_csv(self) -> Path:
        return self.out / "loss.csv"

    @property
    def evals_csv(self) -> Path:
        return self.out / "evals.csv"

    def snapshot(self) -> Path:
        return self.out / "snapshots" / f"step_{self.step:07d}.pt"

    def resume(self, data_path) -> None:
        """Continue from ``last.pt``: weights, optimiser, LR schedule, EMA, step, clocks and RNG states (the run
        must have the same config and dataset)."""
        payload = read_checkpoint(self.last, env_id=self.data.env_id, config=self.cfg)
        if payload["dataset"]["fingerprint"] != self.data.fingerprint:
            raise CheckpointError(f"{self.last} was trained on dataset {payload['dataset']['path']} (fingerprint "
                                  f"{payload['dataset']['fingerprint']}), not {data_path} ({self.data.fingerprint}); "
                                  "use another --out")
        frozen = {k: v.clone() for k, v in self.agent.state_dict().items() if k.startswith("encoder.crop_cnn.")} \
            if self.cfg.encoder.appearance == "frozen" else {}
        self.agent.load_state_dict(payload["model"])
        if any(not torch.equal(v, self.agent.state_dict()[k]) for k, v in frozen.items()):
            raise CheckpointError(f"{self.last}'s frozen appearance CNN is not {self.out / APPEARANCE_FILE}, whose "
                                  "features the demos were cached with; use another --out")
        self.optimizer.load_state_dict(payload["optimizer"])
        self.scheduler.load_state_dict(payload["lr_scheduler"])
        self.ema.load_state_dict(payload["ema"])
        self.step, self.wall = int(payload["step"]), float(payload["wall_s"])
        self.cpu = float(payload.get("cpu_s", 0.0))
        torch.set_rng_state(payload["rng"]["torch"])
        self.agent.generator.set_state(payload["rng"]["noise"])
        self.batch_gen.set_state(payload["rng"]["batch"])

    def trim_logs(self) -> set[int]:
        """Start this call's ``loss.csv`` and (when it evaluates) ``evals.csv`` from the rows up to `step`; returns
        the steps ``evals.csv`` then holds."""
        _keep_rows(self.loss_csv, CSV_FIELDS, self.step, LOSS_LINE_END)
        if not self.eval_every:
            return set()
        return {int(r["step"]) for r in _keep_rows(self.evals_csv, EVAL_FIELDS, self.step, EVALS_LINE_END)}

    def save(self, path: Path, resumable: bool) -> None:
        """A resumable checkpoint (everything `resume` reads) or, with ``resumable=False``, the EMA weights alone."""
        if resumable:
            payload = checkpoint_payload(self.agent, self.info, self.ema.state_dict(),
                                         optimizer=self.optimizer.state_dict(),
                                         lr_scheduler=self.scheduler.state_dict(), step=self.step, wall_s=self.wall,
                                         cpu_s=self.cpu, rng={"torch": torch.get_rng_state(),
                                                              "noise": self.agent.generator.get_state(),
                                                              "batch": self.batch_gen.get_state()})
        else:
            with _ema_weights(self.agent, self.ema):
                payload = checkpoint_payload(self.agent, self.info, None, step=self.step, wall_s=self.wall,
                                             cpu_s=self.cpu, weights="ema")
        save_checkpoint(path, payload)

    def start_clocks(self) -> None:
        """Set the clocks' origins so that they read `wall` and `cpu` now."""
        self.t0, self.c0 = time.perf_counter() - self.wall, time.process_time() - self.cpu

    def train_step(self, index: np.ndarray) -> float:
        """One optimiser step on a batch of the windows `index` holds; returns its loss and reads the clocks."""
        rows = index[torch.randint(len(index), (self.cfg.train.batch_size,), generator=self.batch_gen).numpy()]
        loss, logs = self.agent(self.data.batch(rows))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.scheduler.step()
        self.ema.step(self.agent.parameters())
        self.step += 1
        self.wall, self.cpu = time.perf_counter() - self.t0, time.process_time() - self.c0
        return logs["loss"]

    def val_loss(self, val_rows: np.ndarray) -> str:
        """The EMA weights' validation loss on `val_rows`, as ``loss.csv`` writes it."""
        with _ema_weights(self.agent, self.ema):
            return f"{_val_loss(self.agent, self.data, val_rows):.5f}"

    def log_row(self, writer: csv.DictWriter, losses: list[float], val: str) -> None:
        """Write this step's ``loss.csv`` row: the mean of the training `losses` since the last row, and `val`."""
        writer.writerow({"step": self.step, "minutes": f"{self.wall / 60:.3f}", "cpu_minutes": f"{self.cpu / 60:.3f}",
                         "loss": f"{np.mean(losses):.5f}", "lr": f"{self.scheduler.get_last_lr()[0]:.3e}",
                         "val_loss": val})

    def checkpoint(self) -> None:
        """Save ``last.pt``, an EMA snapshot at the config's interval and at the last step, and ``loss.png``."""
        t = self.cfg.train
        self.save(self.last, resumable=True)
        if self.step % t.checkpoint_every == 0 or self.step == t.steps:
            self.save(self.snapshot(), resumable=False)
        plot_losses(self.loss_csv, self.out / "loss.png", f"{self.cfg.method} / {self.cfg.tier}")

    def evaluate_now(self) -> None:
        """Evaluate the EMA weights of this step, append the ``evals.csv`` row, and leave the time it took out of
        the training clocks."""
        w_eval = time.perf_counter()
        snapshot = None
        if self.eval_workers > 1:  # on `eval_workers` processes, each loading this step's EMA snapshot
            snapshot = self.snapshot()
            if not snapshot.exists():
                self.save(snapshot, resumable=False)
        records, own, spent = _in_training_eval(self.agent, self.ema, self.data, self.threads, snapshot,
                                                self.eval_workers)
        self.eval_cpu += spent
        rate = float(np.mean([r["success"] for r in records]))
        row = {"step": self.step, "minutes": f"{self.wall / 60:.3f}", "cpu_minutes": f"{self.cpu / 60:.3f}",
               "episodes": len(records), "success_rate": f"{rate:.3f}",
               "mean_subtasks": f"{np.mean([r['subtasks_completed'] for r in records]):.3f}",
               "eval_cpu_minutes": f"{spent / 60:.3f}",
               "eval_wall_minutes": f"{(time.perf_counter() - w_eval) / 60:.3f}"}
        with open(self.evals_csv, "a", newline="") as f:
            csv.DictWriter(f, EVAL_FIELDS, lineterminator=EVALS_LINE_END).writerow(row)
        self.bar.write(f"step {self.step}: success {rate:.0%} of {len(records)} (EMA weights)")
        self.c0 += own  # evaluation is not training time (the workers' CPU never entered this process's clock)
        self.t0 += time.perf_counter() - w_eval

    def fit(self, index: np.ndarray, val_rows: np.ndarray, end: int) -> None:
        """Train up to step `end`, logging, validating, checkpointing and evaluating at the config's intervals."""
        t = self.cfg.train
        running: list[float] = []
        with open(self.loss_csv, "a", newline="") as f:
            writer = csv.DictWriter(f, CSV_FIELDS, lineterminator=LOSS_LINE_END)
            while self.step < end:
                running.append(self.train_step(index))
                val = self.val_loss(val_rows) if self.step % t.val_every == 0 or self.step == t.steps else ""
                if self.step % t.log_every == 0 or val:
                    self.log_row(writer, running, val)
                    f.flush()
                    self.bar.set_postfix(loss=f"{np.mean(running):.4f}", **({"val": val} if val else {}))
                    running = []
                if self.step % t.checkpoint_every == 0 or self.step == end:
                    self.checkpoint()
                if self.eval_every and self.step % self.eval_every == 0:
                    self.evaluate_now()
                self.bar.update(1)


def resume_config(out) -> AgentConfig:
    """The config a run directory was started with (to continue it without naming the preset again)."""
    return config_of(read_checkpoint(Path(out) / "last.pt"))


__all__ = ["build_agent", "plot_losses", "resume_config", "train"]
