"""Collect expert demonstrations into an `EpisodeStore`: seeded, parallel, resumable.

Seeds are ``seed, seed + 1, ...``; each is collected once (success or failure) and a rerun skips the seeds the
store already holds, so a killed collection loses only the episodes in flight. Collection stops once the store
holds `episodes` successful demos. Workers are spawned processes (an EGL context does not survive fork), each
with its own env, writing its episodes straight into the store.

``action_noise=sigma`` collects DART-style demos (Laskey et al., 2017): the env executes the expert's action plus
temporally correlated Gaussian noise on the motion dims (`NoisyExecution`), and the demo's ``action`` is the
expert's own action in the state the noise led to; the executed one is kept as ``executed_action``. The motion dims
are those the expert servoes from the current state every step: the tabletop twist (`MOTION_DIMS`), the Spot
base's velocity command on locomotion steps (`SPOT_BASE_DIMS`; its walks re-read the base pose every step; its arm
moves are interpolated joint targets, not servoed, so the arm, the gripper and the mode are never noised). So the
demos show the expert correcting the kind of drift a learned policy makes. The store's metadata records sigma, so a
noisy and a clean collection never mix in one store.
"""

from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from tqdm import tqdm

import sg_bench  # registers the ids (also in spawned workers)
from sg_bench.data.lock import WriterLock, hold_worker_lock, wait_for_workers
from sg_bench.data.store import EpisodeStore, StoreError
from sg_bench.envs import TABLETOP_IDS
from sg_bench.envs.experts import make_expert
from sg_bench.envs.robots.spot import smoothed_mode
from sg_bench.envs.rollout import run_episode
from sg_bench.errors import ConfigError
from sg_bench.processes import die_with_parent
from sg_bench.provenance import provenance

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
MOTION_DIMS = 6
"""The tabletop action's twist (linear and angular velocity); the seventh dim, the gripper, is never noised."""
SPOT_BASE_DIMS, SPOT_MODE_DIM = 3, 10
"""The Spot action's base velocity command (vx, vy, wz) and its mode flag (> 0.5: manipulation, the base still)."""
NOISE_CORRELATION = 0.9
"""Per-step correlation of `NoisyExecution`'s AR(1) noise (about ten control steps of drift, not jitter)."""


class NoisyExecution:
    """A policy running `expert` with AR(1) Gaussian noise on the action's first `motion_dims` dims (the tabletop
    twist, the Spot base): ``n_t = rho n_{t-1} + sqrt(1 - rho^2) sigma eps_t``, executed action ``clip(a + n, -1,
    1)``. With `mode_dim`, only steps whose clean action is in locomotion (that dim at most 0.5) are noised; the
    noise process runs on through the others, so the draws do not depend on the script. ``clean`` is the expert's
    action of the last step, the demo's label. Seeded per episode."""

    def __init__(self, expert, sigma: float, motion_dims: int, seed: int, mode_dim: int | None = None):
        self.expert, self.sigma, self.dims, self.mode_dim = expert, float(sigma), int(motion_dims), mode_dim
        self.rng = np.random.default_rng([int(seed), 0xDA27])
        self.clean: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        self.expert.reset(seed)
        self.noise = np.zeros(self.dims)

    def act(self, obs, info) -> np.ndarray:
        self.clean = np.asarray(self.expert.act(obs, info), dtype=np.float32)
        rho = NOISE_CORRELATION
        self.noise = rho * self.noise + np.sqrt(1 - rho**2) * self.sigma * self.rng.standard_normal(self.dims)
        out = self.clean.copy()
        if self.mode_dim is None or out[self.mode_dim] <= 0.5:
            out[: self.dims] = np.clip(out[: self.dims] + self.noise, -1.0, 1.0)
        return out


def default_episodes(env_id: str) -> int:
    """The paper's demo counts: 400 per Spot task, 300 per tabletop task."""
    return 300 if env_id in TABLETOP_IDS else 400


def dataset_meta(env_id: str, env_kwargs: dict, image_size: int, obs_mode: str = "rgbd",
                 action_noise: float = 0.0, expert_options: dict | None = None) -> dict[str, Any]:
    """What must match for episodes to belong to one dataset (``action_noise`` and ``expert_options`` only when
    there are some, so the stores collected before they existed keep their metadata)."""
    meta = {"env_id": env_id, "env_version": env_id.rsplit("-", 1)[-1], "env_kwargs": env_kwargs,
            "image_size": int(image_size), "obs_mode": obs_mode}
    if action_noise:
        meta["action_noise"] = float(action_noise)
    if expert_options:
        meta["expert_options"] = dict(sorted(expert_options.items()))
    return meta


def make_env(env_id: str, env_kwargs: dict, image_size: int, obs_mode: str = "rgbd") -> gym.Env:
    kwargs = dict(env_kwargs)
    if obs_mode == "rgbd":
        kwargs["image_size"] = image_size
    return gym.make(env_id, obs_mode=obs_mode, **kwargs)


def record_episode(env: gym.Env, expert, seed: int,
                   action_noise: float = 0.0) -> tuple[dict[str, np.ndarray], dict[str, Any], bool]:
    """Run the expert for one episode (its actions executed with `NoisyExecution` noise when `action_noise`);
    returns per-step arrays, episode attrs and success."""
    base = env.unwrapped
    spot = hasattr(expert, "modes")  # the Spot experts record the mode they command
    dims, mode_dim = (SPOT_BASE_DIMS, SPOT_MODE_DIM) if spot else (MOTION_DIMS, None)
    noisy = NoisyExecution(expert, action_noise, dims, seed, mode_dim) if action_noise else None
    model, data = base.model, base.data
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    steps: dict[str, list] = {}

    def push(key, value):
        steps.setdefault(key, []).append(np.asarray(value))

    def before(t, obs, info):  # the state the action is chosen in
        for key, value in obs.items():
            push(key, value)
        scene = base.scene_state()
        push("object_pos", scene["object_pos"])
        push("object_quat", scene["object_quat"])
        push("in_view", np.stack([scene["in_view"][c] for c in base.camera_names]))
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        push("sim_state", state.copy())

    def after(step):
        if noisy is not None:
            push("action", noisy.clean)
            push("executed_action", np.asarray(step.action, dtype=np.float32))
        else:
            push("action", np.asarray(step.action, dtype=np.float32))
        push("reward", np.float32(step.reward))
        push("subtask_success", step.info["subtask_success"])

    rec = run_episode(env, noisy or expert, seed, on_step=after, before_step=before)
    info, truncated = rec.final_info, rec.truncated
    arrays = {k: np.stack(v) for k, v in steps.items()}
    if spot:  # Spot: the raw mode the expert commanded and the supplement's smoothed target
        arrays["mode_raw"] = np.asarray(expert.modes, dtype=np.int8)
        arrays["mode_smoothed"] = smoothed_mode(arrays["mode_raw"])
    extra = {k: v for k, v in info.items()
             if k not in ("is_success", "subtask_names", "subtask_success", "subtasks_completed")}
    attrs = {
        "steps": len(arrays["action"]), "subtask_names": list(info["subtask_names"]),
        "final_subtask_success": [bool(x) for x in info["subtask_success"]],
        "subtasks_completed": int(info["subtasks_completed"]), "truncated": bool(truncated),
        "episode_info": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in extra.items()},
        "object_names": {str(k): v for k, v in base.object_names.items()},
        "expert": type(expert).__name__, "wall_s": round(rec.wall_s, 3),
        **({"action_noise": float(action_noise)} if action_noise else {}),
    }
    return arrays, attrs, bool(info["is_success"])


_WORKER: dict[str, Any] = {}
def _init_process(parent_pid: int, path: str) -> None:
    """Pool initializer: only what cannot fail for a bad config (the env is built by the first task, so its
    errors reach the parent with their message instead of breaking the pool)."""
    die_with_parent(parent_pid)
    _WORKER["worker_lock"] = hold_worker_lock(path)


class _Worker:
    """One env, its expert and a handle on the store (the parent holds the lock), built from `config`."""

    def __init__(self, config: tuple):
        env_id, env_kwargs, image_size, obs_mode, self.action_noise, expert_options, path = config
        self.config = config
        self.env = make_env(env_id, env_kwargs, image_size, obs_mode)
        self.expert = make_expert(self.env, **dict(expert_options))
        self.store = EpisodeStore(path, mode="a", lock=False)

    def collect(self, seed: int) -> tuple[int, bool, int]:
        arrays, attrs, success = record_episode(self.env, self.expert, seed, self.action_noise)
        self.store.write_episode(seed, arrays, attrs, success)
        return seed, success, attrs["steps"]

    def close(self) -> None:
        self.env.close()


def _collect_one(seed: int, config: tuple) -> tuple[int, bool, int]:
    """A pool task: the process's worker is built by its first task (its errors reach the parent)."""
    worker = _WORKER.get("worker")
    if worker is None or worker.config != config:
        _WORKER["worker"] = worker = _Worker(config)
    return worker.collect(seed)


def validate_config(env_id: str, env_kwargs: dict, image_size: int, obs_mode: str = "rgbd",
                    action_noise: float = 0.0, expert_options: dict | None = None) -> None:
    """Build the env (and its expert) once with the given settings, so a bad id, kwarg, size or noise fails here
    with its own message, before any store is touched or worker started."""
    gym.spec(env_id)
    if not 0.0 <= action_noise <= 1.0 or not np.isfinite(action_noise):
        raise ConfigError(f"action_noise={action_noise}: give a standard deviation in [0, 1] of the normalised "
                          "action (FeedAnimals' expert still succeeds at 0.1, about 3 cm off its clean path, and "
                          "fails at 0.2; benchmarks/expert_noise.py)")
    env = make_env(env_id, env_kwargs, image_size, obs_mode)
    try:
        make_expert(env, **(expert_options or {}))
    finally:
        env.close()


def collect(env_id: str, episodes: int, out: str | Path, *, seed: int = 0, workers: int = 1,
            env_kwargs: dict | None = None, image_size: int = 128, obs_mode: str = "rgbd", overwrite: bool = False,
            max_seeds: int | None = None, progress: bool = True, git_commit: str | None = None,
            action_noise: float = 0.0, expert_options: dict | None = None) -> dict[str, Any]:
    """Collect until the store at `out` holds `episodes` successful demos (or `max_seeds` seeds were tried).

    Order: a live writer of `out` is refused at once (with its pid); the env config is validated (nothing
    written if it is bad); the store's writer lock is taken; workers of a killed earlier run are waited for; then
    half-written episodes are removed and the missing seeds collected. Returns the store's summary plus this
    run's counts (``took_over_lock``: the record of a killed holder whose stale lock was taken over). The store
    records `git_commit` (by default the commit this process runs, as `sg_bench.provenance` read it).
    `expert_options`: the scripted expert's script options (`sg_bench.envs.experts.make_expert`), recorded in the
    store's metadata; a store collected with other options is refused.
    """
    if episodes < 1:
        raise ValueError(f"episodes={episodes}: ask for at least 1 successful demo")
    if workers < 1:
        raise ValueError(f"workers={workers}: use at least 1 process")
    env_kwargs = dict(env_kwargs or {})
    WriterLock(out).refuse_if_held()  # a running collector is named before the seconds of building an env
    expert_options = dict(sorted((expert_options or {}).items()))
    validate_config(env_id, env_kwargs, image_size, obs_mode, action_noise, expert_options)
    meta = dataset_meta(env_id, env_kwargs, image_size, obs_mode, action_noise, expert_options)
    with EpisodeStore(out, meta=meta, mode="w" if overwrite else "a", overwrite=overwrite) as store:
        had = float(store.meta.get("action_noise", 0.0))
        if had != float(action_noise):  # a clean request on a noisy store: the store only compares asked keys
            raise StoreError(f"{out} was collected with action_noise={had}, not {action_noise}; collect into "
                             "another --out, or pass --overwrite to replace it")
        had_options = dict(store.meta.get("expert_options") or {})
        if had_options != expert_options:  # likewise: a request without options on a store with some
            raise StoreError(f"{out} was collected with expert options {had_options or 'none'}, not "
                             f"{expert_options or 'none'}; collect into another --out, or pass --overwrite to "
                             "replace it")
        wait_for_workers(out)
        if "package_version" not in store.meta:
            prov = provenance()
            extra = {"package_version": sg_bench.__version__, "git_commit": git_commit or prov["git_commit"],
                     "machine": prov["machine"],
                     "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}
            store.root.attrs.update(extra)
            store.meta.update(extra)
        stale = store.remove_in_flight()
        config = (env_id, env_kwargs, image_size, obs_mode, action_noise, tuple(expert_options.items()), str(out))
        counts = _run(store, env_id, episodes, seed, workers, config,
                      max_seeds if max_seeds is not None else 3 * episodes + 20, progress)
        took_over = store.lock.took_over
    summary = EpisodeStore(out).summary()
    summary.update({**counts, "removed_in_flight": stale, "took_over_lock": took_over})
    return summary


def _run(store: EpisodeStore, desc: str, episodes: int, seed: int, workers: int, config: tuple, max_seeds: int,
         progress: bool) -> dict[str, int]:
    """Roll out seeds not in the store until it holds `episodes` demos; in-process or on `workers` processes."""
    done = store.seeds_done()
    have = len(store.episodes())
    todo = (s for s in range(seed, seed + max_seeds) if s not in done)
    bar = tqdm(total=episodes, initial=min(have, episodes), desc=desc, unit="demo", disable=not progress)
    new_ok = new_fail = 0

    def account(success: bool):
        nonlocal new_ok, new_fail, have
        if success:
            new_ok += 1
            have += 1
            bar.update(1)
        else:
            new_fail += 1
        bar.set_postfix(success=f"{new_ok / max(new_ok + new_fail, 1):.0%}", failed=new_fail)

    try:
        if workers <= 1:
            worker = _Worker(config)
            try:
                for s in todo:
                    if have >= episodes:
                        break
                    account(worker.collect(s)[1])
            finally:
                worker.close()
        else:
            pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_process,
                                       initargs=(os.getpid(), config[-1]))
            pending: set = set()
            try:
                exhausted = False
                while True:
                    while not exhausted and have + len(pending) < episodes and len(pending) < 2 * workers:
                        nxt = next(todo, None)
                        if nxt is None:
                            exhausted = True
                            break
                        pending.add(pool.submit(_collect_one, nxt, config))
                    if not pending or have >= episodes:
                        break
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        account(fut.result()[1])
            finally:
                # episodes already running finish and are kept (stored, counted); queued ones are dropped
                for fut in pending:
                    fut.cancel()
                for fut in wait(pending)[0]:
                    if not fut.cancelled() and fut.exception() is None:
                        account(fut.result()[1])
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
    return {"new_episodes": new_ok, "new_failures": new_fail}


def rerender(path: str | Path, name: str, image_size: int, split: str = "episodes") -> dict[str, np.ndarray]:
    """Camera observations of a stored episode rendered again at `image_size` from its stored sim states.

    The env is rebuilt from the dataset metadata and reset with the episode's seed (which also restores any
    per-episode changes to the model, such as where fixed objects stand), then each step's physics state is set
    and rendered. Returns the camera arrays, (T, ...) each.
    """
    store = EpisodeStore(path)
    group = store.open_episode(name, split)
    meta = store.meta
    env = make_env(meta["env_id"], meta["env_kwargs"], image_size, "rgbd")
    base = env.unwrapped
    env.reset(seed=int(group.attrs["seed"]))
    states = store.read_array(name, "sim_state", split)
    frames: dict[str, list] = {}
    for state in states:
        mujoco.mj_setState(base.model, base.data, state, STATE_SPEC)
        mujoco.mj_forward(base.model, base.data)
        for key, value in base._get_obs().items():
            if key != "proprio":
                frames.setdefault(key, []).append(value)
    env.close()
    return {k: np.stack(v) for k, v in frames.items()}
