"""The belief layer (envs/experts/belief.py) and the knowledge-gated experts."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sg_bench  # noqa: F401  (registers the ids)
from sg_bench.envs.experts import KNOWLEDGE, Belief, make_expert
from sg_bench.envs.experts.memory_demand import markdown_table, measure_episode, summarise
from sg_bench.envs.rollout import run_episode
from sg_bench.envs.tabletop.feed_giraffe import FeedGiraffeEnv
from sg_bench.envs.tabletop.pineapple_bowl import PineappleBowlEnv

UNDER_TABLE = [0.45, 0.0, -0.6]


def _bowl_env(seed: int = 0) -> PineappleBowlEnv:
    env = PineappleBowlEnv(obs_mode="state")
    env.reset(seed=seed)
    return env


def _hide_bowl(env) -> np.ndarray:
    """Move the bowl under the table (out of the wrist camera's view); returns where it stood."""
    before = env.body_pos("bowl")
    env.model.body("bowl").pos = UNDER_TABLE
    mujoco.mj_forward(env.model, env.data)
    return before


def test_observed_keeps_the_last_seen_state_and_knows_nothing_unseen():
    env = _bowl_env()
    belief = Belief(env, "observed")
    belief.update()
    assert belief.visible["bowl"] and belief.known("bowl")
    before = _hide_bowl(env)
    belief.update()
    assert not belief.visible["bowl"]
    np.testing.assert_allclose(belief.pos("bowl"), before)  # where it was last seen, not where it is
    assert not np.allclose(belief.pos("bowl"), env.body_pos("bowl"))
    assert Belief(env, "privileged").pos("bowl") == pytest.approx(env.body_pos("bowl"))

    fresh = Belief(env, "observed")  # never saw the bowl: unknown, and reading it says what to do
    fresh.update()
    assert not fresh.known("bowl")
    with pytest.raises(LookupError, match="look for it"):
        fresh.pos("bowl")


def test_memoryless_guesses_from_the_task_randomisation_once_per_out_of_view_stretch():
    env = _bowl_env()
    belief = Belief(env, "memoryless")
    belief.update()
    true = env.body_pos("bowl")
    assert belief.pos("bowl") == pytest.approx(true)  # in view: the truth
    _hide_bowl(env)
    guesses = []
    for _ in range(6):  # six out-of-view stretches, each a few steps long
        belief.update()
        first = belief.pos("bowl").copy()
        belief.update()
        assert belief.pos("bowl") == pytest.approx(first)  # the guess holds within a stretch
        guesses.append(first)
        env.model.body("bowl").pos = true  # back in view ...
        mujoco.mj_forward(env.model, env.data)
        belief.update()
        assert belief.visible["bowl"] and belief.pos("bowl") == pytest.approx(true)
        _hide_bowl(env)  # ... and out again: a new stretch
    guesses = np.array(guesses)
    (lo_x, lo_y), (hi_x, hi_y) = env.BOWL_XY
    assert np.all((guesses[:, 0] >= lo_x) & (guesses[:, 0] <= hi_x) & (guesses[:, 1] >= lo_y) & (guesses[:, 1] <= hi_y))
    assert len({tuple(g.round(6)) for g in guesses}) == len(guesses)  # redrawn each time


def test_memoryless_guesses_are_seeded_by_the_episode():
    a, b = Belief(_bowl_env(3), "memoryless"), Belief(_bowl_env(3), "memoryless")
    for belief in (a, b):
        _hide_bowl(belief.env)
        belief.update()
    assert a.pos("bowl") == pytest.approx(b.pos("bowl"))


def test_memoryless_giraffe_level_is_uniform_over_the_levels():
    env = FeedGiraffeEnv(obs_mode="state")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    levels = [env.level_at(env.guess_object("giraffe", rng).pos[2]) for _ in range(600)]
    counts = np.bincount(levels, minlength=3) / len(levels)
    assert np.all(np.abs(counts - 1 / 3) < 0.06), counts


def test_the_check_catches_a_target_set_from_an_unseen_object():
    """The invariant's detector: reading the trash can at the start (behind the robot) is flagged."""
    env = gym.make("sg_bench/ThrowTrash-v0", obs_mode="state").unwrapped
    env.reset(seed=0)
    belief = Belief(env, "privileged")
    belief.update()
    assert not belief.visible["trash_can"]
    belief.pos("trash_can")  # what the expert did before its look-around
    assert set(belief.used_before_seen()) == {"trash_can"}


def test_unknown_knowledge_level_names_the_levels():
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state")
    with pytest.raises(ValueError, match=r"knowledge='oracle'.*privileged.*observed.*memoryless"):
        make_expert(env, knowledge="oracle")


@pytest.mark.parametrize("env_id", ["sg_bench/PineappleBowl-v0", "sg_bench/ThrowTrash-v0"])
def test_observed_expert_acts_as_the_privileged_one(env_id):
    """Demos need nothing the cameras did not show: with only what it saw, the expert takes the same actions."""
    env = gym.make(env_id, obs_mode="state")
    runs = {}
    for level in ("privileged", "observed"):
        expert = make_expert(env, level)
        actions = []
        obs, info = env.reset(seed=1)
        expert.reset()
        done = False
        while not done:
            actions.append(expert.act(obs, info))
            obs, _, terminated, truncated, info = env.step(actions[-1])
            done = terminated or truncated
        runs[level] = (np.array(actions), info["is_success"])
    assert runs["observed"][1] and runs["privileged"][1]
    np.testing.assert_array_equal(runs["observed"][0], runs["privileged"][0])


def test_forgetting_costs_feed_giraffe_its_place():
    """Memoryless, the level is a guess once the shelf is out of view: seeds where it guessed wrong fail."""
    env = gym.make("sg_bench/FeedGiraffe-v0", obs_mode="state")
    rows = {level: [measure_episode(env, make_expert(env, level), seed) for seed in range(4)]
            for level in ("observed", "memoryless")}
    assert all(r["success"] for r in rows["observed"])
    assert sum(r["success"] for r in rows["memoryless"]) < 4
    assert all(r["subtask_success"][:2] == [True, True] for r in rows["memoryless"])  # it did locate and pick
    assert all(r["objects"]["giraffe"]["longest_out_steps"] > 50 for r in rows["observed"])
    table = markdown_table(summarise([{"env_id": "sg_bench/FeedGiraffe-v0", "env_kwargs": {}, "knowledge": k, **r}
                                      for k, rs in rows.items() for r in rs]))
    assert "| `FeedGiraffe-v0` | default | 4 | - | **100%** of 4 (100% / 100% / 100%) | **" in table


def test_every_level_drives_the_same_expert_class():
    env = gym.make("sg_bench/CleanTable-v0", obs_mode="state", num_toys=1)
    experts = [make_expert(env, level) for level in KNOWLEDGE]
    assert len({type(e) for e in experts}) == 1
    assert [e.belief.knowledge for e in experts] == list(KNOWLEDGE)
    assert run_episode(env, experts[1], 0).final_info["is_success"]


def test_observed_expert_gives_up_on_an_object_it_never_sees():
    """Knowing only what it saw, the expert cannot place into a bowl it never saw: it looks, then stops (no crash)."""
    env = gym.make("sg_bench/PineappleBowl-v0", obs_mode="state", max_episode_steps=200)
    expert = make_expert(env, "observed")
    obs, info = env.reset(seed=0)
    _hide_bowl(env.unwrapped)
    expert.reset()
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        done = terminated or truncated
    assert expert.gave_up is not None and "'bowl'" in expert.gave_up
    assert info["subtask_success"].tolist() == [True, False]  # it did pick the pineapple it saw


def test_clean_table_expert_surveys_so_a_toy_off_the_start_view_is_stored():
    """Seed 5 with three toys puts the apple near the table's edge away from the cabinet, outside the start view;
    revision 1 of the expert never saw it and closed the drawer without it (2 of 4 subtasks). The survey at the
    start shows it."""
    env = gym.make("sg_bench/CleanTable-v0", obs_mode="state", num_toys=3)
    env.reset(seed=5)
    start = Belief(env.unwrapped, "observed")
    start.update()
    assert not start.visible["apple"]  # the case the survey exists for
    row = measure_episode(env, make_expert(env, "observed"), seed=5)
    assert row["success"] and row["subtask_success"] == [True, True, True, True]


def test_memory_demand_reads_only_the_current_expert_revision():
    """Rows of an older script are not mixed into the table, and a rerun measures the new script's seeds."""
    from sg_bench.envs.experts import expert_revision
    from sg_bench.envs.experts.memory_demand import row_key

    assert expert_revision("sg_bench/CleanTable-v0") == 2 and expert_revision("sg_bench/PineappleBowl-v0") == 1
    base = {"env_kwargs": {"num_toys": 3}, "knowledge": "observed", "steps": 10, "subtasks_completed": 0,
            "subtask_names": ["a"], "objects": {}}
    rows = [{**base, "env_id": "sg_bench/CleanTable-v0", "seed": 0, "success": False, "subtask_success": [False]},
            {**base, "env_id": "sg_bench/CleanTable-v0", "seed": 0, "success": True, "subtask_success": [True],
             "expert_revision": 2},
            {**base, "env_id": "sg_bench/PineappleBowl-v0", "seed": 0, "success": True, "subtask_success": [True]}]
    summary = {s["env_id"]: s for s in summarise(rows)}
    assert summary["sg_bench/CleanTable-v0"]["episodes"] == 1 and summary["sg_bench/CleanTable-v0"]["success"] == 1.0
    assert summary["sg_bench/PineappleBowl-v0"]["episodes"] == 1  # revision 1 is implicit in old rows
    assert row_key(rows[0]) != row_key(rows[1])


def test_a_revised_expert_is_a_new_reference_config():
    from sg_bench.bench.evaluate import EvalConfig, expert_policy

    clean = expert_policy("sg_bench/CleanTable-v0", "observed")
    assert clean == {"expert": True, "knowledge": "observed", "revision": 2}
    assert expert_policy("sg_bench/PineappleBowl-v0", "observed") == {"expert": True, "knowledge": "observed"}
    old = EvalConfig("sg_bench/CleanTable-v0", {"num_toys": 3}, method="expert_observed",
                     policy={"expert": True, "knowledge": "observed"})
    new = EvalConfig("sg_bench/CleanTable-v0", {"num_toys": 3}, method="expert_observed", policy=clean)
    assert old.hash != new.hash
