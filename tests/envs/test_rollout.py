"""The one episode loop (`sg_bench.envs.rollout.run_episode`): policies, hooks, limits and per-component timing."""

import time
from itertools import pairwise

import gymnasium as gym
import numpy as np
import pytest

import sg_bench  # noqa: F401
from sg_bench.envs.experts import make_expert
from sg_bench.envs.rollout import Step, run_episode
from sg_bench.wrappers import SceneGraphObservation

ENV = "sg_bench/PineappleBowl-v0"


def _plain_gymnasium_loop(env, policy, seed):
    obs, info = env.reset(seed=seed)
    policy.reset(seed=seed)
    items, done = [(obs, info)], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        done = terminated or truncated
        items.append((obs, info))
    return items


def test_run_episode_reproduces_a_plain_gymnasium_loop():
    env = gym.make(ENV, obs_mode="state")
    expert = make_expert(env)
    items = _plain_gymnasium_loop(env, expert, 3)
    final_obs, final_info = items[-1][0], items[-1][1]
    last = {}
    rec = run_episode(env, expert, 3, on_step=lambda s: last.update(obs=s.next_obs))
    assert rec.steps == len(items) - 1
    assert rec.success == bool(final_info["is_success"]) is True
    assert rec.subtask_success == tuple(bool(x) for x in final_info["subtask_success"])
    assert rec.subtasks_completed == final_info["subtasks_completed"] == 2
    assert rec.subtask_names == ("pick", "place")
    np.testing.assert_array_equal(last["obs"]["state"], final_obs["state"])
    assert rec.terminated and not rec.truncated
    env.close()


def test_hooks_see_every_step_in_order():
    env = gym.make(ENV, obs_mode="state")
    expert = make_expert(env)
    resets, befores, steps = [], [], []
    rec = run_episode(env, expert, 0, on_reset=lambda o, i: resets.append(o),
                      before_step=lambda t, o, i: befores.append((t, o)), on_step=[steps.append])
    assert len(resets) == 1
    assert [t for t, _ in befores] == list(range(rec.steps)) == [s.t for s in steps]
    assert befores[0][1] is resets[0]
    for a, b in pairwise(steps):
        assert b.obs is a.next_obs  # each action is chosen from the previous step's observation
    assert all(isinstance(s, Step) for s in steps)
    assert [s.done for s in steps] == [False] * (rec.steps - 1) + [True]
    assert sum(s.reward for s in steps) == pytest.approx(2.0)  # one per subtask completed
    env.close()


class ConstantPolicy:
    """The policy contract at its smallest: reset(seed) and act(obs, info)."""

    def __init__(self, dim):
        self.dim, self.resets, self.calls, self.seeds = dim, 0, 0, []

    def reset(self, seed=None):
        self.resets += 1
        self.seeds.append(seed)

    def act(self, obs, info):
        self.calls += 1
        return np.zeros(self.dim, np.float32)


def test_actions_reach_the_env_in_the_action_spaces_dtype():
    env = gym.make(ENV, obs_mode="state")
    seen = []
    policy = ConstantPolicy(7)
    policy.act = lambda obs, info: np.zeros(7, np.float64)
    rec = run_episode(env, policy, 0, max_steps=3, on_step=seen.append)
    assert rec.steps == 3 and all(s.action.dtype == np.float32 for s in seen)


def test_the_loop_resets_the_policy_with_the_episode_seed_and_stops_at_max_steps():
    env = gym.make(ENV, obs_mode="state")
    policy = ConstantPolicy(env.action_space.shape[0])
    rec = run_episode(env, policy, 1, max_steps=5)
    assert (rec.steps, rec.truncated, rec.terminated, rec.success) == (5, True, False, False)
    assert policy.resets == 1 and policy.calls == 5 and policy.seeds == [1]
    with pytest.raises(ValueError, match="max_steps"):
        run_episode(env, policy, 1, max_steps=0)
    with pytest.raises(ValueError, match="not a Policy: it lacks reset and act"):
        run_episode(env, object(), 1)
    env.close()


@pytest.mark.parametrize("action, message", [
    (np.zeros(3), "seed 4, step 2: the policy returned an action of shape \\(3,\\), the env takes \\(7,\\)"),
    (np.full(7, np.nan), "seed 4, step 2: the policy returned NaN or inf at indices \\[0, 1, 2, 3, 4, 5, 6\\]"),
    (["a"] * 7, "seed 4, step 2: the policy returned an action of dtype <U1"),
])
def test_a_bad_action_names_the_episode_and_the_step(action, message):
    from sg_bench.envs.policy import PolicyError

    env = gym.make(ENV, obs_mode="state")
    policy = ConstantPolicy(7)
    good = policy.act
    policy.act = lambda obs, info: action if policy.calls >= 2 else good(obs, info)
    with pytest.raises(PolicyError, match=message):
        run_episode(env, policy, 4)
    env.close()


class SleepyEnv(gym.Env):
    """A task env whose step takes 10 ms."""

    observation_space = gym.spaces.Box(-1, 1, (2,))
    action_space = gym.spaces.Box(-1, 1, (2,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        time.sleep(0.01)
        return np.zeros(2, np.float32), 0.0, False, False, {}


class SlowWrapper(gym.Wrapper):
    """Stands for perception: 40 ms per step above the task env."""

    def step(self, action):
        out = self.env.step(action)
        time.sleep(0.04)
        return out


class SlowPolicy(ConstantPolicy):
    def act(self, obs, info):
        time.sleep(0.02)
        return super().act(obs, info)


def test_time_is_split_into_env_perception_and_policy():
    env = SlowWrapper(SleepyEnv())
    rec = run_episode(env, SlowPolicy(2), 0, max_steps=10)
    ms = rec.ms_per_step()
    assert ms["env_ms"] >= 10.0 and ms["perception_ms"] >= 40.0 and ms["policy_ms"] >= 20.0
    # each sleep lands in its own component: the sum is the step loop's time, none is counted twice
    assert ms["env_ms"] + ms["perception_ms"] + ms["policy_ms"] <= 1e3 * rec.wall_s / rec.steps
    assert "step" not in vars(env.unwrapped)  # the timer left the env as it was
    plain = run_episode(SleepyEnv(), ConstantPolicy(2), 0, max_steps=10)
    assert plain.ms_per_step()["perception_ms"] < 5.0 <= 10.0 <= plain.ms_per_step()["env_ms"]


def test_scene_graph_wrapper_time_counts_as_perception():
    env = SceneGraphObservation(gym.make(ENV, image_size=48))
    expert = make_expert(env)
    rec = run_episode(env, expert, 0, max_steps=15)
    assert rec.steps == 15
    assert rec.perception_s > 0.0 and rec.env_s > 0.0
    bare = gym.make(ENV, image_size=48)
    plain = run_episode(bare, make_expert(bare), 0, max_steps=15)
    # detection, tracking and features cost far more than gymnasium's own wrappers
    assert rec.ms_per_step()["perception_ms"] > 5 * plain.ms_per_step()["perception_ms"]
    env.close()
    bare.close()


def test_a_third_party_env_runs_without_subtask_keys():
    env = gym.make("Pendulum-v1")
    rec = run_episode(env, ConstantPolicy(1), 2, max_steps=7)
    assert (rec.steps, rec.truncated, rec.success, rec.subtask_names, rec.subtasks_completed) == (7, True, False, (), 0)
    full = run_episode(env, ConstantPolicy(1), 2)
    assert full.steps == 200 and full.truncated  # the registry's own limit
