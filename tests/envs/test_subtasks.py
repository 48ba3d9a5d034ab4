"""Each subtask predicate, checked true and false on constructed states."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sg_bench.envs.experts.tabletop import DOWN, GRASP_Z, TabletopExpert, grasp_rotation, rot_y
from sg_bench.envs.tabletop.clean_table import CleanTableEnv
from sg_bench.envs.tabletop.feed_animals import FeedAnimalsEnv
from sg_bench.envs.tabletop.feed_giraffe import FeedGiraffeEnv
from sg_bench.envs.tabletop.pineapple_bowl import PineappleBowlEnv
from sg_bench.errors import ConfigError


def settle(env, steps=10):
    for _ in range(steps):
        env.step(np.array([0, 0, 0, 0, 0, 0, -1.0], np.float32))


def grasp_and_lift(env, body):
    """Use the expert's primitives to really grasp `body` and lift it (no teleporting)."""

    class Lift(TabletopExpert):
        def script(self):
            yield from self.pick(body, grasp_z=GRASP_Z[body], lift_to=0.2)

    lift = Lift(env)
    lift.reset()
    for _ in range(120):
        env.step(lift.act())


def test_pineapple_bowl_predicates():
    env = PineappleBowlEnv(obs_mode="state")
    env.reset(seed=0)
    assert env._evaluate().tolist() == [False, False]
    grasp_and_lift(env, "pineapple")
    assert env.is_lifted("pineapple") and env._evaluate()[0]
    # Released on the table outside the bowl: not placed; released inside the bowl: placed.
    bowl = env.body_pos("bowl")
    env._set_free_pose("pineapple", [bowl[0], bowl[1] + 0.25, 0.0])
    env.controller.reset(env.data, env._start_qpos)
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate().tolist() == [False, False]
    env._set_free_pose("pineapple", [bowl[0], bowl[1], 0.01])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate().tolist() == [False, True]


@pytest.mark.parametrize("animal", ["giraffe", "chicken"])
def test_feed_animals_predicates(animal):
    env = FeedAnimalsEnv(obs_mode="state", animal=animal)
    _, info = env.reset(seed=1)
    assert info["animal"] == animal
    right, wrong = env.target_fruit, ({"pineapple", "apple"} - {env.target_fruit}).pop()
    a = env.body_pos(animal)
    near = a[:2] - 0.1 * a[:2] / np.linalg.norm(a[:2])
    env._set_free_pose(wrong, [*near, 0.0])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert not env._evaluate()[1], "the wrong fruit by the animal is no delivery"
    env._set_free_pose(wrong, [0.35, -0.3 if near[1] > 0 else 0.3, 0.0])
    env._set_free_pose(right, [*near, 0.0])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate()[1]
    assert not env._evaluate()[0], "delivered by hand-placement, never lifted"


def test_feed_giraffe_predicates():
    env = FeedGiraffeEnv(obs_mode="state", level=1)
    _, info = env.reset(seed=2)
    assert info["giraffe_level"] == 1
    assert not env._evaluate()[0], "the giraffe is not visible from the start pose"
    # Look into level 1 from the front, as the expert's scan does: now the giraffe is in view.
    lip = env.lip_center(1)
    q = env.solve_ik(np.array([0.3, lip[1], lip[2] + 0.12]), rot_y(-np.deg2rad(55)) @ DOWN, iters=400)
    env.controller.reset(env.data, q)
    mujoco.mj_forward(env.model, env.data)
    assert env._evaluate()[0]
    # The pineapple on the giraffe's level counts, on another level it does not.
    for level, expected in [(0, False), (2, False), (1, True)]:
        p = env.lip_center(level)
        env._set_free_pose("pineapple", [p[0], p[1], p[2] + 0.002])
        mujoco.mj_forward(env.model, env.data)
        settle(env, 5)
        assert env.shelf_level_of("pineapple") == level
        assert env._evaluate()[2] == expected, f"pineapple on level {level}"


def test_clean_table_predicates():
    env = CleanTableEnv(obs_mode="state", num_toys=2)
    _, info = env.reset(seed=3)
    assert info["num_toys"] == 2 and env.subtask_names == ("store_toy_1", "store_toy_2", "close_drawer")
    drawer = env.body_pos("cabinet_drawer")
    first, second = env.active_toys
    env._set_free_pose(first, [drawer[0] - 0.07, drawer[1], 0.02])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate().tolist() == [True, False, False]
    # Closing the drawer (the stored toy rides along) with a toy still on the table does not count.
    env.data.qpos[env._drawer_qpos] = 0.0
    mujoco.mj_forward(env.model, env.data)
    drawer = env.body_pos("cabinet_drawer")
    env._set_free_pose(first, [drawer[0], drawer[1] - 0.07, 0.02])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env.drawer_opening < 0.015 and env._evaluate().tolist() == [True, False, False]
    # Both toys inside and the drawer closed: every subtask holds.
    env._set_free_pose(second, [drawer[0], drawer[1] + 0.07, 0.02])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate().tolist() == [True, True, True]


def test_clean_table_random_count_completes_unused_subtasks():
    env = CleanTableEnv(obs_mode="state")
    counts = {env.reset(seed=s)[1]["num_toys"] for s in range(12)}
    assert counts == {1, 2, 3}
    assert env.subtask_names == ("store_toy_1", "store_toy_2", "store_toy_3", "close_drawer")
    seed = next(s for s in range(12) if env.reset(seed=s)[1]["num_toys"] == 1)
    env.reset(seed=seed)
    drawer = env.body_pos("cabinet_drawer")
    env._set_free_pose(env.active_toys[0], [drawer[0] - 0.07, drawer[1], 0.02])
    mujoco.mj_forward(env.model, env.data)
    settle(env)
    assert env._evaluate().tolist() == [True, True, True, False]


def test_grasp_rotation_turns_to_the_toy_faces():
    env = CleanTableEnv(obs_mode="state", num_toys=3)
    env.reset(seed=0)
    for toy, period in [("banana", np.pi), ("apple", np.pi / 2)]:
        q = env.data.body(toy).xquat
        yaw = 2 * np.arctan2(q[3], q[0])
        R = grasp_rotation(env.data.body(toy).xquat, toy)
        turn = np.arctan2(R[1, 0], R[0, 0])
        assert abs(turn) <= period / 2 + 1e-9
        assert np.isclose(np.cos((turn - yaw) * 2 * np.pi / period), 1.0)


def test_out_of_range_task_kwargs_name_the_allowed_values():
    with pytest.raises(ValueError, match=r"num_toys=5.*\(1, 2, 3\)"):
        CleanTableEnv(num_toys=5)
    with pytest.raises(ValueError, match="animal='cow'"):
        FeedAnimalsEnv(animal="cow")
    with pytest.raises(ValueError, match="level=3"):
        FeedGiraffeEnv(level=3)
    with pytest.raises(ValueError, match="robot_visual"):
        PineappleBowlEnv(robot_visual="mesh")


def test_throw_trash_predicates():
    from sg_bench.envs.spot.throw_trash import BOX_HALF, ThrowTrashEnv

    env = ThrowTrashEnv(obs_mode="state")
    env.reset(seed=4)
    assert env._evaluate().tolist() == [False, False]
    can = env.body_pos("trash_can")
    # In the gripper, welded, high above the floor: picked (an assisted grasp needs no contact once welded).
    grip = env.data.site("spot/grip").xpos.copy()
    env._set_free_pose("box", grip - [0, 0, BOX_HALF])
    mujoco.mj_forward(env.model, env.data)
    env.grasp._attach(env.data, "box")
    assert env._evaluate().tolist() == [True, False]
    env.data.qpos[env.gripper_qpos] = -1.5  # the finger swung open: the weld lets go
    env.grasp.update(env.data, closing=False)
    assert not env._evaluate()[0], "released: not held any more"
    # Released into the can: in_can; on the floor beside it: not.
    env._set_free_pose("box", [can[0], can[1], 0.05])
    mujoco.mj_forward(env.model, env.data)
    env.grasp.reset(env.data)
    for _ in range(5):
        mujoco.mj_step(env.model, env.data)
    assert env._evaluate().tolist() == [False, True]
    env._set_free_pose("box", [can[0] + 0.4, can[1], 0.0])
    mujoco.mj_forward(env.model, env.data)
    assert env._evaluate().tolist() == [False, False]
    # The can is behind the robot: out of the front camera's view at the start.
    env.reset(seed=4)
    assert not env.in_view("front")[env.object_id("trash_can") - 1]
    assert env.in_view("front")[env.object_id("box") - 1]


def test_heat_up_tea_predicates():
    from sg_bench.envs.spot.heat_up_tea import MW_WALL, OPENED, WIDE_OPEN, HeatUpTeaEnv

    env = HeatUpTeaEnv(obs_mode="state")
    env.reset(seed=3)
    assert env._evaluate().tolist() == [False, False, False]
    # The microwave is ahead, the cup off to the right along the counter: only one of them is in the front view.
    seen = env.in_view("front")
    assert seen[env.object_id("microwave_door") - 1] and not seen[env.object_id("cup") - 1]
    # The door: opened beyond 20 degrees counts, a crack does not; it keeps the angle it is left at.
    env.data.qpos[env.door_qpos] = OPENED / 2
    assert not env._evaluate()[0]
    env.data.qpos[env.door_qpos] = 0.8
    env.data.qfrc_applied[env.door_dof] = 0.5  # a push below the hinge's friction (a draught, a brush)
    for _ in range(200):
        mujoco.mj_step(env.model, env.data)
    env.data.qfrc_applied[env.door_dof] = 0.0
    # (frictionless, the same push turns it 0.085 rad; the soft friction constraint lets it creep ~2 mrad)
    assert env._evaluate()[0] and abs(env.door_angle() - 0.8) < 0.01, "hinge friction holds the door"
    # The cup, welded in the gripper and lifted: picked; released: not any more.
    env.grasp._attach(env.data, "cup")
    env._set_free_pose("cup", env.data.body("cup").xpos + [0, 0, 0.1])
    mujoco.mj_forward(env.model, env.data)
    assert env._evaluate()[1]
    env.data.qpos[env.gripper_qpos] = -1.5
    env.grasp.update(env.data, closing=False)
    assert not env._evaluate()[1]
    # Upright on the oven's floor: inside; the same spot but lying on its side, or on the counter in front: not.
    floor = env.from_microwave([0.0, 0.0, MW_WALL])
    env._set_free_pose("cup", floor)
    for _ in range(50):
        mujoco.mj_step(env.model, env.data)
    assert env.cup_inside() and not env._evaluate()[2], "inside, but the door was never pushed wide open"
    env.data.qpos[env.door_qpos] = WIDE_OPEN + 0.05
    mujoco.mj_forward(env.model, env.data)
    assert env.cup_inside() and env._evaluate()[2]
    assert env.data.body("cup").xpos[2] > floor[2] - 0.005, "the cup stands on the oven floor"
    quat = env.model.jnt_qposadr[env.model.body("cup").jntadr[0]] + 3
    env.data.qpos[quat : quat + 4] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]  # on its side
    mujoco.mj_forward(env.model, env.data)
    assert not env.cup_inside()
    env._set_free_pose("cup", env.from_microwave([-0.45, 0.0, 0.0]))
    mujoco.mj_forward(env.model, env.data)
    assert not env.cup_inside()


def test_heat_up_tea_long_is_the_same_builder_further_apart():
    import gymnasium as gym

    ids = ("sg_bench/HeatUpTea-v0", "sg_bench/HeatUpTeaLong-v0")
    short, long = (gym.make(i, obs_mode="state").unwrapped for i in ids)
    assert type(short) is type(long)
    gaps = []
    for env in (short, long):
        env.reset(seed=0)
        gaps.append(np.linalg.norm(env.data.body("cup_table").xpos[:2] - env.microwave_frame()[0]))
    assert gaps[0] < 3.5 and gaps[1] > 20
    # Heat-up Tea keeps the cup along the counter to the microwave's right; the long variant behind the robot.
    assert (short.layout, long.layout) == ("side", "behind")
    from sg_bench.envs.spot.heat_up_tea import MW_DEPTH, SIDE_DEPTH

    local = short.to_microwave(short.data.body("cup_table").xpos)
    assert local[1] < -2.0 and abs(local[0] - (SIDE_DEPTH - MW_DEPTH / 2)) < 1e-6, "along the counter, to its right"
    with pytest.raises(ValueError, match="cup_distance"):
        type(short)(cup_distance=(1.0, 0.5))
    with pytest.raises(ValueError, match="layout"):
        type(short)(layout="upstairs")


def test_heat_up_tea_gives_its_door_handle_in_the_state_where_asked():
    """``grasp_points_in_state=True`` appends the handle, the point the expert's gripper closes on, in the state's
    frame; without it the state is as it was."""
    import gymnasium as gym

    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode

    plain = gym.make("sg_bench/HeatUpTea-v0", obs_mode="state")
    env = gym.make("sg_bench/HeatUpTea-v0", obs_mode="state", grasp_points_in_state=True)
    body = gym.make("sg_bench/HeatUpTea-v0", obs_mode="state", grasp_points_in_state=True, state_frame="body")
    n = plain.observation_space["state"].shape[0]
    assert env.observation_space["state"].shape[0] == body.observation_space["state"].shape[0] == n + 3
    s_plain, s_world = plain.reset(seed=5)[0]["state"], env.reset(seed=5)[0]["state"]
    np.testing.assert_array_equal(s_world[:n], s_plain)
    u = env.unwrapped
    handle = u.from_microwave(u.handle())
    np.testing.assert_allclose(s_world[n:], handle, atol=1e-5)
    closing = []
    run_episode(env, make_expert(env, knowledge="privileged"), 5, max_steps=110,
                on_step=lambda *a: closing.append((u.holding("microwave_door"), env.unwrapped._state_vector()[n:],
                                                   u.grip_position())))
    held = [(point, grip) for is_held, point, grip in closing if is_held]
    assert held, "the expert holds the door within 110 steps"
    assert np.linalg.norm(held[0][0] - held[0][1]) < 0.03, "the point is where the gripper holds the handle"
    # in the base frame: the same point relative to the base, turned by its yaw
    b = body.unwrapped
    body.reset(seed=5)
    for _ in range(20):
        body.step(np.array([0.6, 0.2, 0.5] + [0.0] * (body.action_space.shape[0] - 3), dtype=np.float32))
    x, y, yaw = b.base.pose(b.data)
    assert abs(yaw) > 0.3
    rel = b.from_microwave(b.handle()) - [x, y, 0]
    rot = np.array([[np.cos(yaw), np.sin(yaw), 0], [-np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(b._state_vector()[n:], rot @ rel, atol=1e-5)
    with pytest.raises(ConfigError, match=r"grasp_points_in_state='yes': give True or False"):
        gym.make("sg_bench/HeatUpTea-v0", grasp_points_in_state="yes")
    for e in (plain, env, body):
        e.close()
