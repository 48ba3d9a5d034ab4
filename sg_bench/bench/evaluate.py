"""Evaluate a policy (a learned agent or a scripted expert at a knowledge level) on a task: one row per episode.

Evaluation seeds are ``EVAL_SEED_BASE + k`` (k = 0, 1, ...; `sg_bench.envs.rollout.EVAL_SEED`), the same for
every method and disjoint from the training demos (collection uses seeds 0, 1, ... far below the base); seeds
below the base are refused. A policy whose ``reset`` takes a ``seed`` is reset with the episode's seed (a
diffusion agent's sampling noise), so an evaluation is reproducible. Each
episode goes through `sg_bench.envs.rollout.run_episode` with the task's memory probe attached, and its row
(see `sg_bench.bench.results`) is appended to the results log as soon as it ends, so a killed evaluation loses
at most the episode in flight and a rerun skips the seeds already logged.
With ``workers=N`` the episodes run on N spawned processes (each its own env and policy, each appending its
own rows under the log's lock), which die with the process that spawned them.

The first `videos` episodes are also written as mp4: the overview camera, the policy's first camera beside it
(with the scene-graph overlay of `sg_bench.wrappers.visualize` when the env is graph-wrapped) and the subtask
progress written on the frame.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
from tqdm import tqdm

import sg_bench  # noqa: F401  (registers the env ids)
from sg_bench.bench.attribution import GraspProbe, PerceptionAudit
from sg_bench.bench.memory import OutOfViewProbe
from sg_bench.bench.results import ResultsLog, config_hash, episode_key, provenance, scenario_of, task_name
from sg_bench.envs.experts import KNOWLEDGE, expert_revision, make_expert
from sg_bench.envs.policy import PolicyError, check_policy
from sg_bench.envs.rollout import EVAL_SEED, EpisodeRecord, run_episode, run_episodes
from sg_bench.envs.spot.base import STATE_FRAMES
from sg_bench.errors import ConfigError
from sg_bench.wrappers import SceneGraphObservation
from sg_bench.wrappers.graph_core import SceneGraphConfig, learned_detector_path
from sg_bench.wrappers.visualize import graph_frame

EVAL_SEED_BASE = EVAL_SEED
VIDEO_MIN_HEIGHT = 256
HASH_FREE_POLICY = ("checkpoint", "checkpoint_cpu_s", "train_windows")
"""Fields of a checkpoint policy's info that are not part of the evaluated configuration's identity."""


def eval_seeds(episodes: int, start: int = 0) -> tuple[int, ...]:
    """The evaluation seeds of every method: ``EVAL_SEED_BASE + start + k`` for k < episodes."""
    if episodes < 1 or start < 0:
        raise ConfigError(f"episodes={episodes} must be >= 1 and start={start} >= 0")
    return tuple(range(EVAL_SEED_BASE + start, EVAL_SEED_BASE + start + episodes))


def expert_method(knowledge: str) -> str:
    """The method name of an expert reference row: ``expert_privileged`` and so on."""
    if knowledge not in KNOWLEDGE:
        raise ConfigError(f"knowledge={knowledge!r}: use one of {KNOWLEDGE}")
    return f"expert_{knowledge}"


def expert_policy(env_id: str, knowledge: str) -> dict[str, Any]:
    """The ``policy`` entry of an expert reference's `EvalConfig`: the knowledge level, and the expert's revision
    from 2 on (so a changed script is a new config hash and its old rows are superseded)."""
    expert_method(knowledge)
    revision = expert_revision(env_id)
    return {"expert": True, "knowledge": knowledge, **({"revision": revision} if revision > 1 else {})}


def expert_factory(knowledge: str) -> Callable[[gym.Env], Any]:
    """``env -> expert`` at a knowledge level (`sg_bench.envs.experts.KNOWLEDGE`)."""
    expert_method(knowledge)
    return partial(make_expert, knowledge=knowledge)  # a partial pickles: `evaluate(workers=N)` can send it


@dataclass(frozen=True)
class EvalConfig:
    """Everything that defines an evaluation cell except the episode seeds (its hash goes into every row)."""

    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    method: str = "policy"
    tier: str = "quick"
    obs_mode: str = "state"
    """``"state"`` (no rendering; experts, the oracle) or ``"rgbd"`` (cameras)."""
    image_size: int = 128
    graph_kwargs: dict[str, Any] | None = None
    """`SceneGraphObservation` kwargs, or None for no graph wrapper."""
    train_seed: int | None = None
    """The training seed of a learned policy (None for experts)."""
    policy: dict[str, Any] = field(default_factory=dict)
    """What identifies the policy: knowledge level, checkpoint path and fingerprint, agent config."""
    state_frame: str = "world"
    """The frame of the privileged ``state``'s object poses (the Spot envs' ``state_frame``): what the policy
    observes, not the task, so it is not one of the scenario's `env_kwargs`. Recorded only where not the world's."""

    def __post_init__(self):
        gym.spec(self.env_id)  # an unknown id fails here, naming it
        if self.state_frame not in STATE_FRAMES:
            raise ConfigError(f"state_frame={self.state_frame!r}: use one of {STATE_FRAMES}")
        if self.state_frame != "world" and "state_frame" in self.env_kwargs:
            raise ConfigError(f"state_frame={self.state_frame!r} and env_kwargs state_frame="
                              f"{self.env_kwargs['state_frame']!r}: give the frame once")
        if self.obs_mode not in ("state", "rgbd"):
            raise ConfigError(f"obs_mode={self.obs_mode!r}: use 'state' or 'rgbd'")
        if self.graph_kwargs is not None and self.obs_mode != "rgbd":
            raise ConfigError("the scene-graph wrapper reads cameras: use obs_mode='rgbd' with graph_kwargs")

    @property
    def task(self) -> str:
        return task_name(self.env_id)

    @property
    def scenario(self) -> str:
        return scenario_of(self.env_id, self.env_kwargs)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if d["state_frame"] == "world":  # the default: the rows (and hashes) of every world-frame config as before
            del d["state_frame"]
        return json.loads(json.dumps(d, sort_keys=True, default=str))

    @property
    def hash(self) -> str:
        """The evaluated configuration's identity: everything but where a checkpoint file lies, what training it
        cost and how many windows its store held (all follow from its content, ``policy["checkpoint_sha256"]``),
        so a run moved to another folder or machine, or evaluated by a version that records more, keeps its rows."""
        d = self.to_dict()
        if isinstance(d.get("policy"), dict):
            d["policy"] = {k: v for k, v in d["policy"].items() if k not in HASH_FREE_POLICY}
        return config_hash(d)

    def make_env(self, render: bool = False) -> gym.Env:
        kwargs = dict(self.env_kwargs)
        if self.obs_mode == "rgbd":
            kwargs["image_size"] = self.image_size
        if self.state_frame != "world":
            kwargs["state_frame"] = self.state_frame
        env = gym.make(self.env_id, obs_mode=self.obs_mode, render_mode="rgb_array" if render else None, **kwargs)
        if self.graph_kwargs is not None:
            env = SceneGraphObservation(env, **self.graph_kwargs)
        return env


def _with_graph(cfg: EvalConfig, flag: str, what: str, set_kwargs: dict[str, Any]) -> EvalConfig:
    """`cfg` with the keys of `set_kwargs` replaced in its scene-graph wrapper's kwargs (a value None drops the key,
    the wrapper's default); a `ConfigError` naming `flag` for a policy that observes no graph (`what` says why)."""
    if cfg.graph_kwargs is None:
        raise ConfigError(f"{flag}: {cfg.method} observes no scene graph ({what}); evaluate a graph policy "
                          "(scene_graph, visible_objects, ...)")
    kwargs = {k: v for k, v in cfg.graph_kwargs.items() if k not in set_kwargs}
    return replace(cfg, graph_kwargs=kwargs | {k: v for k, v in set_kwargs.items() if v is not None})


def with_perception_noise(cfg: EvalConfig, level: str, noise_seed: int = 0) -> EvalConfig:
    """`cfg` with its scene-graph wrapper's perception noise set to `level` (a `ConfigError` for a policy that
    observes no graph: the noise sits between the detector and the graph)."""
    default = level == "oracle" and not noise_seed
    return _with_graph(cfg, f"--perception-noise {level}", "the noise sits between the detector and the graph",
                       {"noise": None if default else level, "noise_seed": None if default else int(noise_seed)})


def with_detector(cfg: EvalConfig, detector: str) -> EvalConfig:
    """`cfg` with its scene-graph wrapper's detector set to `detector` (``"ground_truth"`` or ``"learned:PATH"``:
    `sg_bench.wrappers.graph_core.SceneGraphConfig.detector`); a `ConfigError` for a policy that observes no graph,
    a spec the wrapper does not know, or a learned detector's file that is not there."""
    cfg = _with_graph(cfg, f"--detector {detector}", "the detector builds the graph",
                      {"detector": None if detector == "ground_truth" else detector})
    path = learned_detector_path(detector)
    if path is not None and not Path(path).is_file():
        raise ConfigError(f"--detector {detector}: no file {path!r}; train one with "
                          "`python benchmarks/learned_detector.py` (it writes segmenter.pt) and give its path")
    SceneGraphConfig(detector=detector)  # refuses an unknown spec with the accepted forms
    return cfg


def detector_label(graph_kwargs: dict | None) -> str | None:
    """What built a row's graph: ``"ground_truth"`` (the simulator's segmentation), ``"learned:<folder>/<file>"``
    (the learned detector's file, by its last two path parts), or None for a policy without a graph."""
    if graph_kwargs is None:
        return None
    detector = graph_kwargs.get("detector", "ground_truth")
    path = learned_detector_path(detector)
    return detector if path is None else f"learned:{Path(path).parent.name}/{Path(path).name}"


def episode_row(cfg: EvalConfig, rec: EpisodeRecord, command: str | None, prov: dict[str, Any]) -> dict[str, Any]:
    """The results row of one episode (columns: `sg_bench.bench.results.COLUMNS`)."""
    ms = rec.ms_per_step()
    return {
        "task": cfg.task, "scenario": cfg.scenario, "method": cfg.method, "tier": cfg.tier,
        "train_seed": cfg.train_seed, "seed": rec.seed, "subtasks_completed": rec.subtasks_completed,
        "num_subtasks": len(rec.subtask_names), "success": rec.success, "steps": rec.steps,
        "truncated": rec.truncated, "sim_unstable": bool(rec.final_info.get("sim_unstable", False)),
        "perception_noise": (cfg.graph_kwargs or {}).get("noise", "oracle") if cfg.graph_kwargs is not None else None,
        "perception_detector": detector_label(cfg.graph_kwargs),
        **{k: round(v, 4) for k, v in ms.items()},
        "reset_ms": round(1e3 * rec.reset_s, 3), "wall_s": round(rec.wall_s, 3),
        "subtask_names": list(rec.subtask_names), "subtask_success": list(rec.subtask_success),
        **rec.extras, "env_id": cfg.env_id, "env_kwargs": cfg.env_kwargs, "config_hash": cfg.hash,
        "config": cfg.to_dict(), "command": command, **prov,
    }


def failed_row(cfg: EvalConfig, env: gym.Env, seed: int, error: str, command: str | None,
               prov: dict[str, Any]) -> dict[str, Any]:
    """The row of an episode whose policy failed (``policy_error`` says how): a failure with no subtask done."""
    names = tuple(getattr(env.unwrapped, "subtask_names", ()))
    rec = EpisodeRecord(seed=seed, steps=0, success=False, subtasks_completed=0, subtask_names=names,
                        subtask_success=(False,) * len(names), terminated=False, truncated=True, env_s=0.0,
                        perception_s=0.0, policy_s=0.0, reset_s=0.0, wall_s=0.0)
    return {**episode_row(cfg, rec, command, prov), "policy_error": error}


def _text_scale(texts: list[str], height: int, width: int) -> float:
    """The font scale for the frame's height, shrunk so the widest line fits its width (a state policy's frame is
    the overview alone), down to a legible minimum."""
    scale = max(height / 400, 0.35)
    widest = max((cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, scale, 3)[0][0] for t in texts), default=0)
    return max(min(scale, scale * (width - 12) / max(widest, 1)), 0.3)


def _put_text(img: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
    img = np.ascontiguousarray(img)
    scale = _text_scale([text for text, _ in lines], *img.shape[:2])
    y = int(14 * scale / 0.5)
    for text, color in lines:
        cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)
        y += int(16 * scale / 0.5)
    return img


class VideoRecorder:
    """`run_episode` hooks that build annotated frames: overview | policy camera (graph overlay), subtasks."""

    def __init__(self, env: gym.Env, title: str):
        self.env, self.title, self.frames = env, title, []
        base = env.unwrapped
        self.cam = base.camera_names[0] if base.camera_names else None

    def _frame(self, t: int, obs: dict, info: dict) -> None:
        overview = self.env.render()
        parts = [overview]
        key = f"{self.cam}_rgb"
        if isinstance(obs, dict) and key in obs:
            view = obs[key]
            if "sg_node_mask" in obs:
                view = graph_frame(view, obs, obs[f"{self.cam}_extrinsics"][:3, 3])
            h = overview.shape[0]
            view = cv2.resize(view, (int(round(view.shape[1] * h / view.shape[0])), h),
                              interpolation=cv2.INTER_NEAREST)
            parts.append(view)
        img = np.concatenate(parts, axis=1)
        up = -(-VIDEO_MIN_HEIGHT // img.shape[0])  # whole-number upscale so the text stays legible
        if up > 1:
            img = np.repeat(np.repeat(img, up, axis=0), up, axis=1)
        lines = [(f"{self.title}  t={t}", (255, 255, 255))]
        for name, ok in zip(info["subtask_names"], info["subtask_success"], strict=True):
            lines.append((f"[{'x' if ok else ' '}] {name}", (80, 230, 80) if ok else (230, 230, 230)))
        self.frames.append(_put_text(img, lines))

    def on_reset(self, obs, info) -> None:
        self.frames = []
        self._frame(0, obs, info)

    def on_step(self, step) -> None:
        self._frame(step.t + 1, step.next_obs, step.info)

    def write(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(path, self.frames, fps=int(self.env.unwrapped.control_hz), macro_block_size=1)
        return path


class _Episodes:
    """One env and its policy with the per-episode probes: runs evaluation episodes, logs and returns their rows
    (in the calling process, or in each worker of `evaluate(workers=N)`)."""

    def __init__(self, policy_factory: Callable[[gym.Env], Any], cfg: EvalConfig, log: ResultsLog | None,
                 videos: int, video_dir: str | Path | None, command: str | None, prov: dict[str, Any],
                 on_error: str = "stop"):
        self.cfg, self.log, self.videos, self.video_dir, self.command, self.prov, self.on_error = (
            cfg, log, videos, video_dir, command, prov, on_error)
        self.env = cfg.make_env(render=videos > 0)
        try:
            self.policy = policy_factory(self.env)
            check_policy(self.policy, "the policy factory's result")
            self.probe, self.audit, self.grasps = OutOfViewProbe(self.env, cfg.task), PerceptionAudit(self.env), \
                GraspProbe(self.env)
        except BaseException:
            self.env.close()
            raise

    def run(self, k: int, seed: int) -> dict[str, Any]:
        """Episode `seed`, the `k`-th of the evaluation (the first `videos` are recorded)."""
        cfg, policy = self.cfg, self.policy
        on_reset = [self.probe.on_reset, self.audit.on_reset, self.grasps.on_reset]
        on_step = [self.probe.on_step, self.audit.on_step, self.grasps.on_step]
        video = None
        if k < self.videos:
            video = VideoRecorder(self.env, f"{cfg.task} {cfg.method} seed {seed}")
            on_reset.append(video.on_reset)
            on_step.append(video.on_step)
        try:
            rec = run_episode(self.env, policy, seed, on_step=on_step, on_reset=on_reset)
        except PolicyError as exc:
            if self.on_error != "record":
                raise
            row = failed_row(cfg, self.env, seed, str(exc), self.command, self.prov)
            if self.log is not None:
                self.log.append(row)
            return row
        rec.extras.update(self.probe.result())
        rec.extras.update(self.audit.result(rec.success, rec.steps))
        rec.extras.update(self.grasps.result())
        row = episode_row(cfg, rec, self.command, self.prov)
        if video is not None:
            name = f"{cfg.task}_{cfg.scenario}_{cfg.method}_{cfg.tier}_seed{seed}.mp4".replace("=", "")
            row["video"] = str(video.write(Path(self.video_dir) / name))
        if self.log is not None:
            self.log.append(row)
        return row

    def close(self) -> None:
        self.env.close()


def evaluate(policy_factory: Callable[[gym.Env], Any], env_id: str, episodes: int, seeds: tuple[int, ...] | None = None,
             *, config: EvalConfig | None = None, log: ResultsLog | str | Path | None = None, videos: int = 0,
             video_dir: str | Path | None = None, command: str | None = None, progress: bool = False,
             workers: int = 1, on_error: str = "stop", **config_kwargs) -> list[dict[str, Any]]:
    """Evaluate ``policy_factory(env)`` on `episodes` seeds of `env_id`; returns the rows of every episode asked
    for (logged before, or run now and appended to `log`).

    `config` (or `config_kwargs` for `EvalConfig`: env_kwargs, method, tier, obs_mode, graph_kwargs, ...) says
    how to build the env and what the rows are labelled. `seeds` defaults to ``eval_seeds(episodes)``.

    ``workers=N`` runs the episodes on N spawned processes, each with its own env and its own
    ``policy_factory(env)`` (so the factory must pickle: `expert_factory`, or
    `sg_bench.bench.learned.CheckpointPolicy` for a checkpoint) and each appending its rows to `log` as they end.
    An episode's row does not depend on the process that ran it (its seed fixes the env and the policy's noise),
    only its timing columns do; a torch policy should run one thread per worker.

    A `PolicyError` in an episode (a bad action, a user's policy that raised) stops the evaluation with
    ``on_error="stop"``; with ``"record"`` the episode is logged as a failure with its ``policy_error`` and the
    evaluation goes on.
    """
    if on_error not in ("stop", "record"):
        raise ConfigError(f"on_error={on_error!r}: use 'stop' or 'record'")
    cfg = config or EvalConfig(env_id, **config_kwargs)
    if config is not None and (config_kwargs or config.env_id != env_id):
        raise ConfigError("give either config= or EvalConfig fields, and config.env_id must equal env_id")
    seeds = tuple(int(s) for s in (seeds if seeds is not None else eval_seeds(episodes)))
    if len(seeds) != episodes:
        raise ConfigError(f"{len(seeds)} seeds given for episodes={episodes}")
    low = [s for s in seeds if s < EVAL_SEED_BASE]
    if low:
        raise ConfigError(f"evaluation seeds {low[:5]} are below EVAL_SEED_BASE={EVAL_SEED_BASE}, where training "
                         f"demos are collected; use eval_seeds(n) (seeds {EVAL_SEED_BASE} + k)")
    if videos and video_dir is None:
        raise ConfigError("videos > 0 needs video_dir")
    if workers < 1:
        raise ConfigError(f"workers={workers}: use at least 1 process")
    log = ResultsLog(log) if log is not None and not isinstance(log, ResultsLog) else log
    prov = provenance()
    logged = {episode_key(r): r for r in log.rows()} if log is not None else {}
    rows: list[dict[str, Any]] = []
    todo = []
    for k, seed in enumerate(seeds):
        probe_row = {"env_id": cfg.env_id, "env_kwargs": cfg.env_kwargs, "method": cfg.method, "tier": cfg.tier,
                     "train_seed": cfg.train_seed, "config_hash": cfg.hash, "seed": seed}
        key = episode_key(probe_row)
        if key in logged:
            rows.append(logged[key])
        else:
            todo.append((k, seed))
    if not todo:
        return rows
    bar = tqdm(total=len(todo), desc=f"{cfg.task} {cfg.scenario} {cfg.method}", disable=not progress)
    setup = (policy_factory, cfg, log, videos, video_dir, command, prov, on_error)
    if workers > 1 and len(todo) > 1:
        try:
            pickle.dumps(setup)
        except Exception as e:
            raise ConfigError(f"workers={workers} needs a policy factory that pickles ({e}); pass "
                              "expert_factory(level) or CheckpointPolicy(path), or use workers=1") from e
    try:  # on workers, an error lets running episodes finish (they stay logged) and drops queued ones
        for row in run_episodes(_Episodes, setup, todo, workers):
            rows.append(row)
            bar.update(1)
    finally:
        bar.close()
    return sorted(rows, key=lambda r: r["seed"])


__all__ = ["EVAL_SEED_BASE", "KNOWLEDGE", "EvalConfig", "VideoRecorder", "episode_row", "eval_seeds", "evaluate",
           "expert_factory", "expert_method", "expert_policy"]
