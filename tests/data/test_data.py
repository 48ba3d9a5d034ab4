"""Demonstrations: collection, the crash-safe store, kill-and-resume, the window reader, bad stores."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.cli import main
from sg_bench.data.collect import collect, dataset_meta, rerender
from sg_bench.data.dataset import EpisodeWindows
from sg_bench.data.lock import wait_for_workers
from sg_bench.data.store import EpisodeStore, StoreError
from sg_bench.errors import ConfigError
from sg_bench.provenance import git_commit

ENV = "sg_bench/PineappleBowl-v0"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "pb"
    summary = collect(ENV, 3, path, image_size=32, progress=False, git_commit="test")
    assert summary["episodes"] == 3 and summary["new_episodes"] == 3
    return path


def test_store_layout_and_metadata(dataset):
    store = EpisodeStore(dataset)
    assert store.episodes() == ["ep_000000", "ep_000001", "ep_000002"]
    assert store.meta["env_id"] == ENV and store.meta["env_version"] == "v0" and store.meta["image_size"] == 32
    assert store.meta["git_commit"] == "test" and store.meta["package_version"] == sg_bench.__version__
    ep = store.open_episode("ep_000001")
    t = ep.attrs["steps"]
    assert ep.attrs["seed"] == 1 and ep.attrs["success"] and ep.attrs["expert"] == "PineappleBowlExpert"
    assert ep["wrist_rgb"].shape == (t, 32, 32, 3) and ep["wrist_depth"].shape == (t, 32, 32)
    assert ep["action"].shape == (t, 7) and ep["subtask_success"].shape == (t, 2)
    assert ep["in_view"].shape == (t, 1, 2) and ep["sim_state"].shape[0] == t
    assert np.asarray(ep["subtask_success"])[-1].all()


def test_stored_episode_replays_in_the_env(dataset):
    """The actions, re-executed from the same seed, reproduce the stored proprio step by step."""
    store = EpisodeStore(dataset)
    actions = store.read_array("ep_000002", "action")
    proprio = store.read_array("ep_000002", "proprio")
    env = gym.make(ENV, obs_mode="state")
    obs, _ = env.reset(seed=2)
    for t, action in enumerate(actions):
        np.testing.assert_allclose(obs["proprio"], proprio[t], atol=1e-6)
        obs, *_ = env.step(action)


def test_windows_pad_the_episode_edges(dataset):
    ds = EpisodeWindows(dataset, obs_keys=("proprio", "wrist_rgb"), horizon=16, n_obs_steps=2, n_action_steps=8)
    lengths = ds.lengths
    assert len(ds) == sum(t - 16 + 7 + 1 + 1 for t in lengths)
    first = ds[0]
    assert first["proprio"].shape == (2, 22) and first["wrist_rgb"].shape == (2, 32, 32, 3)
    assert first["action"].shape == (16, 7)
    np.testing.assert_array_equal(first["proprio"][0], first["proprio"][1])  # step -1 repeats step 0
    store = EpisodeStore(dataset)
    acts = store.read_array("ep_000000", "action")
    np.testing.assert_array_equal(first["action"][1:], acts[:15])
    last = ds[int(lengths[0]) - 16 + 7]  # the last window of episode 0 runs past its end
    np.testing.assert_array_equal(last["action"][-1], acts[-1])
    np.testing.assert_array_equal(last["action"][-2], acts[-1])
    stats = ds.stats(["action"])["action"]
    assert stats["min"].shape == (7,) and np.all(stats["min"] >= -1) and np.all(stats["max"] <= 1)


def test_rerender_from_sim_state(dataset):
    store = EpisodeStore(dataset)
    same = rerender(dataset, "ep_000000", image_size=32)
    np.testing.assert_array_equal(same["wrist_rgb"], store.read_array("ep_000000", "wrist_rgb"))
    bigger = rerender(dataset, "ep_000000", image_size=48)
    assert bigger["wrist_rgb"].shape[1:] == (48, 48, 3)


def _children(pid: int) -> list[int]:
    """Pids whose parent is `pid` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_collector(out, episodes, workers):
    code = ("from sg_bench.data.collect import collect; "
            f"collect({ENV!r}, {episodes}, {str(out)!r}, obs_mode='state', workers={workers}, progress=False)")
    return subprocess.Popen([sys.executable, "-c", code])


def _wait_for(predicate, timeout_s=180.0):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_kill_9_with_two_workers_then_an_immediate_rerun(tmp_path):
    """kill -9 of the collector: its spawned workers die with it, and a rerun started at once loses, redoes and
    leaves behind nothing."""
    out = tmp_path / "killed"
    proc = _start_collector(out, 12, workers=2)
    try:
        assert _wait_for(lambda: (out / "episodes").is_dir() and len(EpisodeStore(out).episodes()) >= 2)
        workers = [p for p in _children(proc.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(workers) == 2, "two spawned workers were running"
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    before = EpisodeStore(out).episodes()
    summary = collect(ENV, 6, out, obs_mode="state", progress=False)  # at once, no waiting
    assert not any(_alive(p) for p in workers), "the killed run's workers are gone"
    assert summary["took_over_lock"]["pid"] == proc.pid, "the dead collector's lock was taken over"
    store = EpisodeStore(out)
    after = store.episodes()
    assert 2 <= len(before) < 12 and set(before) <= set(after) and len(after) == max(6, len(before)), "nothing lost"
    assert not store.in_flight(), "no half-written episode left"
    seeds = sorted(store.seeds_done())
    assert seeds == list(range(len(seeds))), "each seed once"
    assert summary["new_episodes"] == len(after) - len(before)
    assert store.verify() == []
    for name in after:
        assert store.read_array(name, "action").shape[0] == store.open_episode(name).attrs["steps"]


def test_a_second_collector_is_refused_at_once_with_the_holders_pid(tmp_path):
    out = tmp_path / "busy"
    proc = _start_collector(out, 50, workers=1)
    try:
        assert _wait_for(lambda: (out / ".lock").exists() and str(proc.pid) in (out / ".lock").read_text())
        t0 = time.perf_counter()
        with pytest.raises(StoreError, match=f"being written by pid {proc.pid} on .*one writer at a time"):
            collect(ENV, 3, out, obs_mode="state", progress=False)
        refused_after = time.perf_counter() - t0
        assert proc.poll() is None, "the first collector keeps running"
    finally:
        proc.kill()
        proc.wait()
    assert refused_after < 2, f"refused after {refused_after:.1f} s: before building an env or any rollout"
    summary = collect(ENV, 1, out, obs_mode="state", progress=False)
    assert summary["took_over_lock"]["pid"] == proc.pid and not EpisodeStore(out).in_flight()


def test_a_new_collector_waits_for_orphaned_workers(tmp_path):
    """A process still holding the workers' lock (a worker of a killed run) keeps a new collector from writing."""
    out = tmp_path / "orphans"
    out.mkdir()
    code = (f"import time; from sg_bench.data.lock import hold_worker_lock; hold_worker_lock({str(out)!r}); "
            "time.sleep(60)")
    orphan = subprocess.Popen([sys.executable, "-c", code])
    try:
        assert _wait_for(lambda: orphan.pid in _lock_holders(out / ".workers.lock"))
        with pytest.raises(StoreError, match=f"pids \\[{orphan.pid}\\]\\) still hold"):
            wait_for_workers(out, timeout_s=0.5)
    finally:
        orphan.kill()
        orphan.wait()
    wait_for_workers(out, timeout_s=0.5)  # returns once the orphan is gone


def _lock_holders(path: Path) -> list[int]:
    pids = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if any(str(fd.readlink()) == str(path) for fd in (proc / "fd").iterdir()):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def test_bad_config_with_two_workers_gives_the_real_reason(tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(TypeError, match="unknown kwarg.*'bogus'"):
        collect(ENV, 2, out, env_kwargs={"bogus": 1}, image_size=16, workers=2, progress=False)
    with pytest.raises(ValueError, match="image_size=8"):
        collect(ENV, 2, out, image_size=8, workers=2, progress=False)
    assert not out.exists(), "a bad config writes nothing"
    with pytest.raises(ValueError, match="episodes=0"):
        collect(ENV, 0, out, progress=False)


def test_an_empty_store_takes_new_settings(tmp_path):
    out = tmp_path / "empty"
    EpisodeStore(out, meta=dataset_meta(ENV, {}, 8, "state"), mode="a").close()  # a run that died before a demo
    summary = collect(ENV, 1, out, image_size=32, obs_mode="state", progress=False)
    store = EpisodeStore(out)
    assert summary["episodes"] == 1 and store.meta["image_size"] == 32
    assert store.meta["git_commit"] == git_commit()  # no commit named (the sweep's stores): the process's own
    with pytest.raises(StoreError, match="image_size=32, not 64"):  # once it holds a demo, settings are fixed
        collect(ENV, 2, out, image_size=64, obs_mode="state", progress=False)


@pytest.mark.parametrize("argv", [["collect", "--out", "X", "--episodes", "0"],
                                  ["collect", "--out", "X", "--episodes", "-1"],
                                  ["collect", "--out", "X", "--workers", "0"],
                                  ["inspect", "X", "--episodes", "-1"]])
def test_cli_refuses_non_positive_counts(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "X").exists()


def test_mismatched_or_existing_store_is_refused(dataset, tmp_path):
    with pytest.raises(StoreError, match="image_size=32, not 64"):
        collect(ENV, 3, dataset, image_size=64, progress=False)
    with pytest.raises(StoreError, match="env_id="):
        collect("sg_bench/FeedAnimals-v0", 3, dataset, image_size=32, progress=False)
    assert len(EpisodeStore(dataset).episodes()) == 3, "nothing was overwritten"
    with pytest.raises(StoreError, match="--overwrite"):
        EpisodeStore(dataset, mode="w")
    other = tmp_path / "not_a_store"
    other.mkdir()
    with pytest.raises(StoreError, match="not an sg_bench episode store"):
        EpisodeStore(other)


def test_noisy_execution_records_the_experts_corrections(tmp_path):
    """DART-style demos: the env runs the expert's action plus correlated noise on the twist (never the gripper),
    the demo's label is the expert's own action; the noise is seeded by the episode; noisy and clean collections
    never share a store; a Spot expert's base is noised while it walks, nothing else."""
    from sg_bench.data.collect import record_episode
    from sg_bench.envs.experts import make_expert

    path = tmp_path / "noisy"
    summary = collect(ENV, 2, path, obs_mode="state", action_noise=0.1, progress=False)
    assert summary["episodes"] == 2
    store = EpisodeStore(path)
    assert store.meta["action_noise"] == 0.1
    assert "action_noise" not in dataset_meta(ENV, {}, 128, "state")  # clean stores keep their old metadata
    for name in store.episodes():
        label, run = store.read_array(name, "action"), store.read_array(name, "executed_action")
        assert label.shape == run.shape and np.all(np.abs(label) <= 1) and np.all(np.abs(run) <= 1)
        assert np.abs(run[:, :6] - label[:, :6]).mean() > 0.02  # the twist was noised
        assert np.array_equal(run[:, 6], label[:, 6])  # the gripper never
    if importlib.util.find_spec("torch") is not None:  # the agents replay what was executed, not the labels
        from sg_bench.agents.dataset import replay_env, replay_episode

        name = store.episodes()[0]
        replayed = replay_episode(store, name, ("proprio",), replay_env(store))  # raises if it left the path
        assert np.allclose(replayed["proprio"], store.read_array(name, "proprio"), atol=1e-4)
    env = gym.make(ENV, obs_mode="state")
    expert = make_expert(env)
    first, _, _ = record_episode(env, expert, 5, 0.1)
    again, _, _ = record_episode(env, expert, 5, 0.1)
    clean, _, _ = record_episode(env, expert, 5)
    assert np.array_equal(first["executed_action"], again["executed_action"])  # seeded by the episode
    assert "executed_action" not in clean and len(clean["action"]) != len(first["action"])
    with pytest.raises(StoreError, match="action_noise=0.1, not 0"):
        collect(ENV, 3, path, obs_mode="state", progress=False)
    clean_store = tmp_path / "clean"
    collect(ENV, 1, clean_store, obs_mode="state", progress=False)
    with pytest.raises(StoreError, match="action_noise=None, not 0.1"):
        collect(ENV, 2, clean_store, obs_mode="state", action_noise=0.1, progress=False)
    assert len(EpisodeStore(clean_store).episodes()) == 1
    assert len(EpisodeStore(path).episodes()) == 2, "the refused runs wrote nothing"
    for bad in (float("nan"), -0.1, 2.0):
        with pytest.raises(ConfigError, match="standard deviation in"):
            collect(ENV, 1, tmp_path / "bad", obs_mode="state", action_noise=bad, progress=False)
    assert not (tmp_path / "bad").exists()
    spot = tmp_path / "spot"  # a Spot expert's walks are noised, nothing else
    assert collect("sg_bench/ThrowTrash-v0", 1, spot, obs_mode="state", action_noise=0.1, progress=False)[
        "episodes"] == 1
    spot_store = EpisodeStore(spot)
    name = spot_store.episodes()[0]
    label, run = spot_store.read_array(name, "action"), spot_store.read_array(name, "executed_action")
    walking = label[:, 10] <= 0.5
    assert walking.any() and (~walking).any()
    assert np.abs(run[walking, :3] - label[walking, :3]).mean() > 0.02  # the base command on locomotion steps
    assert np.array_equal(run[~walking], label[~walking])  # manipulation steps run as labelled
    assert np.array_equal(run[:, 3:], label[:, 3:])  # the arm, the gripper and the mode never


def test_expert_options_choose_the_script_and_travel_with_the_store(tmp_path):
    """CleanTable's expert stores the nearest toy first, or with toy_order=listed the first of its kinds
    (pineapple, apple, banana); the option is checked, recorded in the store, and a store of other options is
    refused either way."""
    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode

    ct = "sg_bench/CleanTable-v0"
    env = gym.make(ct, obs_mode="state", num_toys=2)
    base = env.unwrapped
    stored = {}
    for order in ("nearest", "listed"):
        seq: list[str] = []

        def on_step(step, seq=seq):
            seq.extend(t for t in base.active_toys if base.in_drawer(t) and t not in seq)
        assert run_episode(env, make_expert(env, toy_order=order), 0, on_step=on_step).final_info["is_success"]
        stored[order] = seq
    assert stored == {"nearest": ["banana", "pineapple"], "listed": ["pineapple", "banana"]}
    with pytest.raises(ConfigError, match=r"toy_order='random': choose one of \('nearest', 'listed'\)"):
        make_expert(env, toy_order="random")
    with pytest.raises(ConfigError, match=r"offers toy_order \(nearest/listed\)"):
        make_expert(env, order="listed")
    with pytest.raises(ConfigError, match="PineappleBowlExpert offers none"):
        make_expert(gym.make(ENV, obs_mode="state"), toy_order="listed")

    path = tmp_path / "listed"
    assert main(["collect", "--env", ct, "--kwarg", "num_toys=2", "--episodes", "1", "--out", str(path),
                 "--obs-mode", "state", "--workers", "1", "--expert-option", "toy_order=listed", "--quiet"]) == 0
    store = EpisodeStore(path)
    assert store.meta["expert_options"] == {"toy_order": "listed"} and store.meta["obs_mode"] == "state"
    assert "expert_options" not in dataset_meta(ct, {}, 128, "state")  # stores without options keep their metadata
    with pytest.raises(StoreError, match=r"expert options \{'toy_order': 'listed'\}, not none"):
        collect(ct, 2, path, env_kwargs={"num_toys": 2}, obs_mode="state", progress=False)
    plain = tmp_path / "nearest"
    collect(ct, 1, plain, env_kwargs={"num_toys": 2}, obs_mode="state", progress=False)
    with pytest.raises(StoreError, match=r"expert_options=None, not \{'toy_order': 'listed'\}"):
        collect(ct, 2, plain, env_kwargs={"num_toys": 2}, obs_mode="state", progress=False,
                expert_options={"toy_order": "listed"})
    assert len(EpisodeStore(path).episodes()) == len(EpisodeStore(plain).episodes()) == 1, "refused runs wrote nothing"
    with pytest.raises(ConfigError, match="choose one of"):
        collect(ct, 1, tmp_path / "bad", obs_mode="state", progress=False, expert_options={"toy_order": "far"})
    assert not (tmp_path / "bad").exists()


def test_spot_experts_stop_at_the_standoff_or_off_it_with_stop_varied():
    """ThrowTrash's expert stops to grasp the box at its standoff (the box 0.8 m straight ahead of the base), or
    with stop=varied at a stop drawn per approach, and the IK still reaches the box from there."""
    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.experts.spot import STOP_REACH, STOP_YAW
    from sg_bench.envs.rollout import run_episode

    env = gym.make("sg_bench/ThrowTrash-v0", obs_mode="state")
    base = env.unwrapped

    def box_at_stop(stop: str, seed: int) -> np.ndarray:
        """The box in the base frame at the first arm move (the base has stopped in front of the box)."""
        seen: list[np.ndarray] = []

        def on_step(step):
            if step.action[10] > 0.5 and not seen:
                x, y, yaw = base.base.pose(base.data)
                d = base.data.body("box").xpos[:2] - [x, y]
                seen.append(np.array([np.cos(yaw) * d[0] + np.sin(yaw) * d[1],
                                      -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]]))
        assert run_episode(env, make_expert(env, stop=stop), seed, on_step=on_step).final_info["is_success"]
        return seen[0]

    exact = np.array([box_at_stop("exact", s) for s in range(2)])
    varied = np.array([box_at_stop("varied", s) for s in range(4)])
    assert np.abs(exact[:, 1]).max() < 0.01 and np.ptp(exact[:, 0]) < 0.01, "the standoff, straight ahead"
    assert np.ptp(varied[:, 1]) > 0.03 and np.abs(varied[:, 1]).max() < 0.9 * STOP_YAW + 0.01
    assert np.abs(varied[:, 0] - exact[0, 0]).max() < STOP_REACH + 0.01
    with pytest.raises(ConfigError, match=r"stop='random': choose one of \('exact', 'varied', 'varied_all'\)"):
        make_expert(env, stop="random")


def test_heat_up_tea_expert_varies_the_door_stop_only_with_stop_varied_all():
    """Before the microwave door's handle the expert stops facing the oven (within the walk's 0.05 rad) with
    stop=exact and stop=varied alike; with stop=varied_all its heading is drawn off that, and the arm still grasps
    the handle from there."""
    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.experts.spot import STOP_YAW
    from sg_bench.envs.rollout import run_episode

    env = gym.make("sg_bench/HeatUpTea-v0", obs_mode="state")
    base = env.unwrapped

    def door_stop(stop: str, seed: int) -> float:
        """The base's heading off the oven's at its first arm move (stopped before the door), once it held the door."""
        heading: list[float] = []
        held: set = set()

        def on_step(step):
            if step.action[10] > 0.5 and not heading:
                q = base.data.body("microwave").xquat
                oven = np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
                heading.append((base.base.pose(base.data)[2] - oven + np.pi) % (2 * np.pi) - np.pi)
            held.add(base.grasp.held)
        run_episode(env, make_expert(env, stop=stop), seed, on_step=on_step, max_steps=250)
        assert "microwave_door" in held, f"stop={stop} seed {seed}: the door's handle was never grasped"
        return heading[0]

    exact = [door_stop("exact", s) for s in range(3)]
    assert [door_stop("varied", s) for s in range(3)] == exact, "varied leaves the door's stop as it is"
    assert max(map(abs, exact)) < 0.06
    varied_all = np.abs([door_stop("varied_all", s) for s in range(4)])
    assert varied_all.max() > 0.08 and varied_all.max() < STOP_YAW + 0.06


def test_corrupt_store_is_rejected_with_the_fix(dataset, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(dataset, broken)
    (broken / "episodes" / "ep_000001" / "zarr.json").write_text("{not json")
    store = EpisodeStore(broken)
    with pytest.raises(StoreError, match="ep_000001.*corrupt"):
        store.open_episode("ep_000001")
    with pytest.raises(StoreError, match="corrupt"):
        EpisodeWindows(broken)
    chunk = next(p for p in (broken / "episodes" / "ep_000002" / "action" / "c").rglob("*") if p.is_file())
    chunk.write_bytes(b"garbage")
    with pytest.raises(StoreError, match="ep_000002/action: a chunk does not decode"):
        EpisodeStore(broken).read_array("ep_000002", "action")
    (broken / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group",
                                                  "attributes": {"format": "x"}}))
    with pytest.raises(StoreError, match="format 'x'"):
        EpisodeStore(broken)


def test_cli_collect_and_inspect(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["collect", "--env", ENV, "--episodes", "1", "--out", str(out), "--size", "32", "--workers", "1",
                 "--quiet"]) == 0
    assert main(["inspect", str(out), "--strip", str(tmp_path / "s.png"), "--frames", "3"]) == 0
    text = capsys.readouterr().out
    assert "demos 1, failures 0" in text and "KiB/step" in text
    assert main(["collect", "--env", ENV, "--episodes", "1", "--out", str(out), "--size", "64", "--quiet"]) == 3
    assert "image_size=32, not 64" in capsys.readouterr().err


def test_spot_demos_store_raw_and_smoothed_modes(tmp_path):
    from sg_bench.envs.robots.spot import MODE_THRESHOLD

    out = tmp_path / "spot"
    collect("sg_bench/ThrowTrash-v0", 1, out, image_size=32, progress=False)
    store = EpisodeStore(out)
    name = store.episodes()[0]
    raw = store.read_array(name, "mode_raw")
    smooth = store.read_array(name, "mode_smoothed")
    action_mode = store.read_array(name, "action")[:, 10]
    np.testing.assert_array_equal(raw, (action_mode > MODE_THRESHOLD).astype(np.int8))
    assert set(np.unique(raw)) == {0, 1}, "the expert walks and manipulates"
    switches = np.flatnonzero(np.diff(raw)) + 1
    np.testing.assert_allclose(smooth[switches[0]], 0.5, atol=0.02)
