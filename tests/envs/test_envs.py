"""The shared suite every registered sg_bench env goes through (contract of DESIGN.md section 4)."""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sg_bench  # noqa: F401  (registers the ids)
from sg_bench.envs import ALL_IDS
from sg_bench.envs.experts import make_expert
from sg_bench.envs.rollout import run_episode


@pytest.fixture(scope="module", params=ALL_IDS)
def env_id(request):
    return request.param


def _random_actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, *env.action_space.shape)).astype(np.float32)


def test_check_env(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_observation_contract(env_id):
    env = gym.make(env_id, image_size=(64, 80))
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    seen = set()
    for cam in env.unwrapped.camera_names:
        assert obs[f"{cam}_rgb"].shape == (64, 80, 3) and obs[f"{cam}_rgb"].dtype == np.uint8
        assert obs[f"{cam}_depth"].shape == (64, 80) and obs[f"{cam}_depth"].dtype == np.float32
        ids = set(np.unique(obs[f"{cam}_segmentation"]).tolist())
        assert ids <= {0, *env.unwrapped.object_names}
        seen |= ids - {0}
    assert seen, "the start view shows at least one task object"
    assert set(info) >= {"is_success", "subtask_names", "subtask_success", "subtasks_completed"}
    assert info["subtask_names"] == env.unwrapped.subtask_names
    assert info["subtask_success"].dtype == bool and not info["subtask_success"].any()
    assert info["subtasks_completed"] == 0 and info["is_success"] is False
    env.close()


def test_seeded_determinism(env_id):
    a, b = gym.make(env_id), gym.make(env_id)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    for action in _random_actions(a, 5):
        oa, ra, *_ = a.step(action)
        ob, rb, *_ = b.step(action)
    for key in oa:
        np.testing.assert_array_equal(oa[key], ob[key], err_msg=key)
    a.close()
    b.close()


def test_seeds_vary_the_scene(env_id):
    env = gym.make(env_id, obs_mode="state")
    states = [env.reset(seed=s)[0]["state"] for s in range(4)]
    assert all(not np.allclose(states[0], s) for s in states[1:])
    env.close()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(env_id, bad):
    env = gym.make(env_id, obs_mode="state")
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, np.float32)
    action[2] = bad
    with pytest.raises(ValueError, match="non-finite"):
        env.step(action)
    env.close()


def test_wrong_action_shape_raises(env_id):
    env = gym.make(env_id, obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    env.close()


def test_bad_kwargs_fail_at_construction(env_id):
    with pytest.raises(TypeError, match="allowed:.*obs_mode"):
        gym.make(env_id, not_a_kwarg=1)
    with pytest.raises(ValueError, match="obs_mode"):
        gym.make(env_id, obs_mode="pixels")
    with pytest.raises(ValueError, match="image_size"):
        gym.make(env_id, image_size=5)


def test_expert_solves_a_few_seeds(env_id):
    env = gym.make(env_id, obs_mode="state")
    expert = make_expert(env)
    for seed in range(2):
        rec = run_episode(env, expert, seed)
        info = rec.final_info
        assert info["is_success"], f"seed {seed}: subtasks {info['subtask_success']}"
        assert rec.terminated and info["subtasks_completed"] == len(info["subtask_names"])
    env.close()


INVARIANT_SEEDS = 20


def test_expert_sets_no_target_from_an_unseen_object(env_id):
    """No privileged knowledge in the demos: every object whose pose, identity or state the (privileged) expert
    uses to set a target has been in view of an observation camera (never the overview camera) at or before the
    step it is first used, on every seed; and each task's decisive objects are used at all."""
    env = gym.make(env_id, obs_mode="state")
    expert = make_expert(env)
    assert env.unwrapped.overview_camera not in env.unwrapped.camera_names
    for seed in range(INVARIANT_SEEDS):
        run_episode(env, expert, seed)
        belief = expert.belief
        assert belief.used_before_seen() == {}, f"seed {seed}: (first in view, first use) {belief.used_before_seen()}"
        assert set(env.unwrapped.decisive_objects()) <= set(belief.first_use), f"seed {seed}: {belief.first_use}"
    env.close()


def _make(env_id, **kwargs):
    import sg_bench  # noqa: F401,F811  (a spawned worker starts with an empty registry)

    return gym.make(env_id, **kwargs)


def test_async_vector_env_steps_two_copies(env_id):
    # "spawn": a forked child would inherit this process's EGL state, which is not fork-safe.
    envs = gym.vector.AsyncVectorEnv([partial(_make, env_id, image_size=32)] * 2, context="spawn")
    obs, _ = envs.reset(seed=[0, 1])
    cam = gym.spec(env_id).make(obs_mode="state").unwrapped.camera_names[0]
    assert obs[f"{cam}_rgb"].shape == (2, 32, 32, 3)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert obs[f"{cam}_depth"].shape == (2, 32, 32)
    assert not np.array_equal(obs[f"{cam}_rgb"][0], obs[f"{cam}_rgb"][1])
    envs.close()


def test_depth_back_projects_onto_the_objects(env_id):
    """intrinsics, extrinsics, depth and segmentation agree: pixels of an object land on that object."""
    env = gym.make(env_id, image_size=128)
    obs, _ = env.reset(seed=1)
    base = env.unwrapped
    cam = base.camera_names[0]
    K, T = obs[f"{cam}_intrinsics"], obs[f"{cam}_extrinsics"]
    seg, depth = obs[f"{cam}_segmentation"], obs[f"{cam}_depth"]
    rows, cols = np.nonzero(seg > 0)
    z = depth[rows, cols]
    pix = np.stack([cols + 0.5, rows + 0.5, np.ones_like(z)], axis=0)
    pts_cam = (np.linalg.inv(K) @ pix) * z
    pts = (T[:3, :3] @ pts_cam).T + T[:3, 3]
    for oid in np.unique(seg[seg > 0]):
        mine = pts[seg[rows, cols] == oid]
        geoms = base._object_geoms[oid - 1]
        dist = np.min(np.linalg.norm(mine[:, None] - base.data.geom_xpos[geoms][None], axis=-1), axis=1)
        assert np.median(dist) < 0.2, f"object {base.object_names[oid]}: back-projected points far from its geoms"
    env.close()


def test_render_shows_the_overview(env_id):
    env = gym.make(env_id, render_mode="rgb_array", image_size=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 48, 3) and frame.std() > 5
    env.close()


@pytest.mark.parametrize("bad", [["0.1"] * 7, [True] * 7, [1 + 2j] * 7, [object()] * 7])
def test_non_numeric_actions_are_refused_with_the_fix(bad):
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="dtype .*give an array of 7 real numbers"):
        env.step(bad)
    env.close()


@pytest.mark.parametrize("seed", [True, 1.5, "3", -1])
def test_a_seed_that_is_not_a_non_negative_int_is_refused(seed):
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state")
    with pytest.raises(ValueError, match="seed=.*non-negative int"):
        env.reset(seed=seed)
    env.close()


def test_out_of_range_actions_are_clipped_as_documented():
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state")
    assert "clipped" in env.unwrapped._action_doc()
    a, b = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state"), env
    a.reset(seed=0), b.reset(seed=0)
    big = np.full(7, 5.0)
    oa, *_ = a.step(np.clip(big, -1, 1))
    ob, *_ = b.step(big)
    np.testing.assert_array_equal(oa["state"], ob["state"])
    a.close(), b.close()


def test_every_task_card_has_a_version_history_naming_its_version(env_id):
    cls = gym.spec(env_id).entry_point
    module, name = cls.split(":")
    import importlib

    doc = getattr(importlib.import_module(module), name).__doc__
    version = env_id.rsplit("-", 1)[1]
    assert "**Version history.**" in doc and f"``{version}``" in doc.split("**Version history.**")[1]
