"""Collect expert demonstrations into an `EpisodeStore`: seeded, parallel, resumable.

Seeds are ``seed, seed + 1, ...``; each is collected once (success or failure) and a rerun skips the seeds the
store already holds, so a killed collection loses only the episodes in flight. Collection stops once the store
holds `episodes` successful demos. Workers are spawned processes (an EGL context does not survive fork), each
with its own env, writing its episodes straight into the store.
"""

from __future__ import annotations

import platform
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from sg_bench.data.store import EpisodeStore

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def default_episodes(env_id: str) -> int:
    """The paper's demo counts: 400 per Spot task, 300 per tabletop task."""
    from sg_bench.envs import TABLETOP_IDS

    return 300 if env_id in TABLETOP_IDS else 400


def dataset_meta(env_id: str, env_kwargs: dict, image_size: int, obs_mode: str = "rgbd") -> dict[str, Any]:
    """What must match for episodes to belong to one dataset."""
    return {"env_id": env_id, "env_version": env_id.rsplit("-", 1)[-1], "env_kwargs": env_kwargs,
            "image_size": int(image_size), "obs_mode": obs_mode}


def make_env(env_id: str, env_kwargs: dict, image_size: int, obs_mode: str = "rgbd") -> gym.Env:
    import sg_bench  # noqa: F401  (registers the ids in spawned workers)

    kwargs = dict(env_kwargs)
    if obs_mode == "rgbd":
        kwargs["image_size"] = image_size
    return gym.make(env_id, obs_mode=obs_mode, **kwargs)


def record_episode(env: gym.Env, expert, seed: int) -> tuple[dict[str, np.ndarray], dict[str, Any], bool]:
    """Run the expert for one episode; returns per-step arrays, episode attrs and success."""
    base = env.unwrapped
    model, data = base.model, base.data
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    expert.reset()
    steps: dict[str, list] = {}

    def push(key, value):
        steps.setdefault(key, []).append(np.asarray(value))

    done = False
    while not done:
        for key, value in obs.items():
            push(key, value)
        scene = base.scene_state()
        push("object_pos", scene["object_pos"])
        push("object_quat", scene["object_quat"])
        push("in_view", np.stack([scene["in_view"][c] for c in base.camera_names]))
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        push("sim_state", state.copy())
        action = np.asarray(expert.act(obs, info), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        push("action", action)
        push("reward", np.float32(reward))
        push("subtask_success", info["subtask_success"])
        done = terminated or truncated
    arrays = {k: np.stack(v) for k, v in steps.items()}
    if hasattr(expert, "modes"):  # Spot: the raw mode the expert commanded and the supplement's smoothed target
        from sg_bench.envs.robots.spot import smoothed_mode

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
        "expert": type(expert).__name__, "wall_s": round(time.perf_counter() - t0, 3),
    }
    return arrays, attrs, bool(info["is_success"])


_WORKER: dict[str, Any] = {}


def _init_worker(env_id, env_kwargs, image_size, obs_mode, path):
    from sg_bench.envs.experts import make_expert

    env = make_env(env_id, env_kwargs, image_size, obs_mode)
    _WORKER.update(env=env, expert=make_expert(env), store=EpisodeStore(path, mode="a"))


def _collect_one(seed: int) -> tuple[int, bool, int]:
    arrays, attrs, success = record_episode(_WORKER["env"], _WORKER["expert"], seed)
    _WORKER["store"].write_episode(seed, arrays, attrs, success)
    return seed, success, attrs["steps"]


def collect(env_id: str, episodes: int, out: str | Path, *, seed: int = 0, workers: int = 1,
            env_kwargs: dict | None = None, image_size: int = 128, obs_mode: str = "rgbd", overwrite: bool = False,
            max_seeds: int | None = None, progress: bool = True, git_commit: str = "unknown") -> dict[str, Any]:
    """Collect until the store at `out` holds `episodes` successful demos (or `max_seeds` seeds were tried).

    Returns the store's summary plus this run's counts.
    """
    from tqdm import tqdm

    import sg_bench

    env_kwargs = dict(env_kwargs or {})
    gym.spec(env_id)  # an unknown id fails here, before anything is written
    meta = dataset_meta(env_id, env_kwargs, image_size, obs_mode)
    store = EpisodeStore(out, meta=meta, mode="w" if overwrite else "a", overwrite=overwrite)
    if "package_version" not in store.meta:
        extra = {"package_version": sg_bench.__version__, "git_commit": git_commit, "machine": platform.node(),
                 "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        store.root.attrs.update(extra)
        store.meta.update(extra)
    stale = store.remove_in_flight()
    done = store.seeds_done()
    have = len(store.episodes())
    max_seeds = max_seeds if max_seeds is not None else 3 * episodes + 20
    todo = (s for s in range(seed, seed + max_seeds) if s not in done)
    bar = tqdm(total=episodes, initial=min(have, episodes), desc=env_id, unit="demo", disable=not progress)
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

    if workers <= 1:
        _init_worker(env_id, env_kwargs, image_size, obs_mode, str(out))
        for s in todo:
            if have >= episodes:
                break
            account(_collect_one(s)[1])
    else:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                                 initargs=(env_id, env_kwargs, image_size, obs_mode, str(out))) as pool:
            pending = set()
            exhausted = False
            while True:
                while not exhausted and have + len(pending) < episodes and len(pending) < 2 * workers:
                    nxt = next(todo, None)
                    if nxt is None:
                        exhausted = True
                        break
                    pending.add(pool.submit(_collect_one, nxt))
                if not pending:
                    break
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    account(fut.result()[1])
                if have >= episodes:
                    for fut in pending:
                        fut.cancel()
                    finished, _ = wait(pending)
                    for fut in finished:
                        if not fut.cancelled():
                            account(fut.result()[1])
                    break
    bar.close()
    summary = EpisodeStore(out).summary()
    summary.update({"new_episodes": new_ok, "new_failures": new_fail, "removed_in_flight": stale})
    return summary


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
