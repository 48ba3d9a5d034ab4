"""The Spot robot layer: holonomic base, mode masking, cameras, assisted grasp, the smoothed mode signal."""

from __future__ import annotations

import inspect

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sg_bench.envs.assets.objects import _free_body, _geom
from sg_bench.envs.robots.spot import BASE_LIMITS, LEG_STANCE, MAX_SPEED, MAX_YAW_RATE, MODE_THRESHOLD, smoothed_mode
from sg_bench.envs.robots.spot_legs import ACTION_DIM, OBS_DIM, SHIPPED_POLICY
from sg_bench.envs.spot import base as spot_base
from sg_bench.envs.spot.base import ARM_MAX_SPEED, SpotEnv
from sg_bench.errors import ConfigError, CorruptFileError, MissingFileError


class SpotPlayground(SpotEnv):
    """A floor and one box on a stand in front of the robot (a test scene, not a task)."""

    subtask_names = ("box_lifted",)
    graspable = ("box",)
    vocabulary = {"box": ("box",)}
    instruction = "pick up the box"

    def _build_room(self, spec):
        stand = spec.worldbody.add_body(name="stand", pos=[1.0, 0.0, 0.0])
        _geom(stand, "stand/top", mujoco.mjtGeom.mjGEOM_BOX, [0.2, 0.2, 0.2], pos=[0, 0, 0.2], rgba=[0.5, 0.4, 0.3, 1])
        box = _free_body(spec.worldbody, "box", [1.0, 0.0, 0.4])
        _geom(box, "box/geom", mujoco.mjtGeom.mjGEOM_BOX, [0.04, 0.04, 0.04], pos=[0, 0, 0.04], rgba=[0.9, 0.2, 0.2, 1],
              mass=0.3)
        self._add_object("box")
        self._add_object("stand")

    def _initialize_episode(self):
        self._reset_robot()
        self._set_free_pose("box", [1.0 + self.np_random.uniform(-0.05, 0.05), 0.0, 0.4])

    def _evaluate(self):
        return np.array([self.data.body("box").xpos[2] > 0.5])


def action(env, vx=0.0, vy=0.0, wz=0.0, arm=None, gripper=1.0, mode=0.0):
    arm = env.data.ctrl[env.arm_act] if arm is None else arm
    return np.concatenate([[vx, vy, wz], arm, [gripper, mode]]).astype(np.float32)


def test_check_env_and_cameras():
    env = SpotPlayground(image_size=48)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    for cam in ("front", "hand"):
        assert obs[f"{cam}_rgb"].shape == (48, 48, 3) and obs[f"{cam}_extrinsics"].shape == (4, 4)
    assert (obs["front_segmentation"] == env.object_id("stand")).any(), "the front camera sees the stand ahead"
    # The front camera looks along +x, 20 degrees down (OpenCV z axis of the extrinsics).
    z = obs["front_extrinsics"][:3, 2]
    np.testing.assert_allclose(z, [np.cos(np.deg2rad(20)), 0, -np.sin(np.deg2rad(20))], atol=1e-5)
    assert obs["proprio"].shape == (26,)


def test_locomotion_mode_moves_the_base_and_freezes_the_arm():
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    arm_before = env.data.qpos[env.arm_qpos].copy()
    target = arm_before + 0.5  # ignored: the arm is frozen in locomotion mode
    for _ in range(10):
        env.step(action(env, vx=0.5, arm=np.clip(target, *env.arm_range.T), mode=0.0))
    pose = env.base.pose(env.data)
    assert 0.3 < pose[0] < 0.45 and abs(pose[1]) < 1e-3, "0.4 m/s for 1 s, straight ahead"
    np.testing.assert_allclose(env.data.ctrl[env.arm_act], arm_before, atol=1e-9)  # targets frozen
    np.testing.assert_allclose(env.data.qpos[env.arm_qpos], arm_before, atol=0.05)


def test_grip_in_proprio_appends_the_grip_points_world_position_and_follows_the_arm():
    plain, env = SpotPlayground(obs_mode="state"), SpotPlayground(obs_mode="state", grip_in_proprio=True)
    p0, _ = plain.reset(seed=0)
    obs, _ = env.reset(seed=0)
    assert env.observation_space["proprio"].shape == (29,) and obs["proprio"].shape == (29,)
    assert env.proprio_parts()[-1] == ("grip", 3) and [n for n, _ in env.proprio_parts()[:-1]] == [
        n for n, _ in plain.proprio_parts()]
    np.testing.assert_array_equal(obs["proprio"][:26], p0["proprio"])  # the other parts are unchanged
    before = obs["proprio"][26:].copy()
    target = env.data.ctrl[env.arm_act].copy()
    target[1] = -2.0  # swing the shoulder: the hand moves with it
    for _ in range(20):
        obs, *_ = env.step(action(env, arm=target, mode=1.0))
    np.testing.assert_allclose(obs["proprio"][26:], env.grip_position(), atol=1e-5)
    assert np.linalg.norm(obs["proprio"][26:] - before) > 0.1
    with pytest.raises(ConfigError, match="grip_in_proprio='yes': give True or False"):
        SpotPlayground(obs_mode="state", grip_in_proprio="yes")


def test_state_frame_body_gives_the_object_poses_in_the_base_frame():
    world, body = SpotPlayground(obs_mode="state"), SpotPlayground(obs_mode="state", state_frame="body")
    ow, _ = world.reset(seed=0)
    ob, _ = body.reset(seed=0)
    np.testing.assert_allclose(ob["state"], ow["state"], atol=1e-5)  # at reset the base is at the origin, facing +x
    for _ in range(15):  # walk forward while turning left
        ow, *_ = world.step(action(world, vx=0.5, wz=0.8, mode=0.0))
        ob, *_ = body.step(action(body, vx=0.5, wz=0.8, mode=0.0))
    x, y, yaw = body.base.pose(body.data)
    assert yaw > 0.5 and np.hypot(x, y) > 0.2
    box = body.data.body("box")
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(ob["state"][:3], rot.T @ (box.xpos - [x, y, 0]), atol=1e-5)
    turned = np.zeros(9)
    mujoco.mju_quat2Mat(turned, ob["state"][3:7].astype(np.float64))
    np.testing.assert_allclose(turned.reshape(3, 3), rot.T @ box.xmat.reshape(3, 3), atol=1e-5)
    np.testing.assert_allclose(ow["state"][:3], box.xpos, atol=1e-5)  # the world frame is unchanged
    with pytest.raises(ConfigError, match="state_frame='robot' is not supported; choose one of"):
        SpotPlayground(obs_mode="state", state_frame="robot")


def test_manipulation_mode_holds_the_base_and_moves_the_arm():
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    target = env.data.ctrl[env.arm_act].copy()
    target[1] = -2.0  # raise the shoulder
    for _ in range(20):
        env.step(action(env, vx=1.0, wz=1.0, arm=target, mode=1.0))
    np.testing.assert_allclose(env.base.pose(env.data), 0.0, atol=1e-3)  # held in place despite the arm moving
    assert abs(env.data.qpos[env.arm_qpos][1] + 2.0) < 0.05
    # At the threshold exactly, the mode is locomotion.
    env.step(action(env, vx=1.0, mode=MODE_THRESHOLD))
    assert env.base.velocity(env.data)[0] > 0.1


def test_holonomic_base_turns_and_strafes_in_the_body_frame():
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    for _ in range(16):
        env.step(action(env, wz=1.0))  # 1 rad/s for 1.6 s
    yaw = env.base.pose(env.data)[2]
    assert 1.3 < yaw < 1.6
    start = env.base.pose(env.data)
    for _ in range(10):
        env.step(action(env, vx=0.5))  # forward is now +y in the world
    moved = env.base.pose(env.data)[:2] - start[:2]
    assert moved[1] > 0.3 and abs(moved[0]) < 0.15


def test_planar_speed_is_capped_keeping_the_direction():
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    start = env.base.pose(env.data)[:2].copy()
    for _ in range(15):
        env.step(action(env, vx=1.0, vy=1.0))  # (0.8, 0.8) m/s asked: 0.8 m/s along the diagonal, not 1.13
    moved = env.base.pose(env.data)[:2] - start
    assert abs(np.arctan2(moved[1], moved[0]) - np.pi / 4) < 0.05
    v = env.base.velocity(env.data)
    assert abs(np.hypot(v[0], v[1]) - MAX_SPEED) < 0.03


def test_assisted_grasp_welds_and_releases():
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    grasp = env.grasp
    box = env.data.body("box")
    # Closing on nothing engages nothing: the weld needs both jaws on the object.
    assert not grasp.touching(env.data, "box")
    env.grasp.update(env.data, closing=True)
    assert grasp.held is None
    # Put the box between the jaws (test set-up), close the gripper: now the weld engages.
    grip = env.data.site("spot/grip")
    env._set_free_pose("box", grip.xpos - [0, 0, 0.04])
    mujoco.mj_forward(env.model, env.data)
    env.data.ctrl[env.gripper_act] = 0.0
    for _ in range(5):
        mujoco.mj_step(env.model, env.data)
    assert grasp.touching(env.data, "box"), "both jaws close on the box"
    grasp.update(env.data, closing=True)
    assert grasp.held == "box"
    rel = env.data.body("spot/arm_link_wr1").xmat.reshape(3, 3).T @ (box.xpos - env.data.body("spot/arm_link_wr1").xpos)
    for _ in range(10):
        env.step(action(env, wz=0.5))
    wrist = env.data.body("spot/arm_link_wr1")
    rel2 = wrist.xmat.reshape(3, 3).T @ (box.xpos - wrist.xpos)
    np.testing.assert_allclose(rel, rel2, atol=0.01)
    # Opening: still held while the finger swings open, released once it is clear of the box.
    grasp.update(env.data, closing=False)
    assert grasp.held == "box", "the weld holds until the finger has opened"
    for _ in range(10):
        env.step(action(env, gripper=-1.0, mode=1.0))
    assert grasp.held is None and env.data.eq_active[grasp.welds["box"]] == 0
    # The box collides again at once (it must not fall through what it was put on); it did not shoot away.
    assert (env.model.geom_contype[grasp._geoms["box"]] > 0).all()
    dof = env.model.jnt_dofadr[env.model.body("box").jntadr[0]]
    assert np.linalg.norm(env.data.qvel[dof : dof + 3]) < 1.0


def test_learned_base_fails_clearly_until_trained(tmp_path):
    with pytest.raises(MissingFileError, match="holonomic") as err:  # no trained policy file there
        SpotPlayground(base_controller="learned", obs_mode="state", locomotion_policy=str(tmp_path / "missing.npz"))
    assert "missing.npz" in str(err.value) and isinstance(err.value, FileNotFoundError)
    assert "python -m sg_bench.locomotion.train" in str(err.value), "the error says how to train a policy"
    with pytest.raises(ConfigError, match="base_controller='wheels'"):
        SpotPlayground(base_controller="wheels")
    with pytest.raises(ConfigError, match="grasp_mode"):
        SpotPlayground(grasp_mode="magic")


def _policy_file(path, layers=((64, OBS_DIM), (ACTION_DIM, 64)), **extra):
    """A policy file with zero weights (so every action is 0: the legs' targets are the stance)."""
    arrays = {"obs_mean": np.zeros(OBS_DIM, np.float32), "obs_var": np.ones(OBS_DIM, np.float32),
              "epsilon": np.float32(1e-8), "clip_obs": np.float32(10.0), "action_clip": np.float32(2.0),
              "activation": np.array("elu"), "n_layers": np.int64(len(layers)), "obs_dim": np.int64(OBS_DIM)}
    for i, shape in enumerate(layers):
        arrays[f"w{i}"] = np.zeros(shape, np.float32)
        arrays[f"b{i}"] = np.zeros(shape[0], np.float32)
    np.savez(path, **{**arrays, **extra})
    return path


def test_locomotion_policy_is_an_env_kwarg(tmp_path):
    """The learned base runs the file `locomotion_policy` names (here one that always outputs 0: the stance)."""
    still = _policy_file(tmp_path / "still.npz")
    env = SpotPlayground(base_controller="learned", obs_mode="state", locomotion_policy=str(still))
    env.reset(seed=0)
    assert env.base.policy.path == still
    env.step(action(env, vx=1.0))
    np.testing.assert_allclose(env.data.ctrl[env.base.io.leg_act], LEG_STANCE, atol=1e-12)
    shipped = SpotPlayground(base_controller="learned", obs_mode="state")
    assert shipped.base.policy.path == SHIPPED_POLICY
    shipped.reset(seed=0)
    shipped.step(action(shipped, vx=1.0))
    assert np.abs(shipped.data.ctrl[shipped.base.io.leg_act] - LEG_STANCE).max() > 0.01, "the shipped one walks"
    with pytest.raises(ConfigError, match="only base_controller='learned'"):
        SpotPlayground(obs_mode="state", locomotion_policy=str(still))


@pytest.mark.parametrize("damage, message", [
    ("text", "not a readable .npz"),
    ("truncated", "not a readable .npz"),
    ("no_bias", "no 'b1'"),
    ("obs_dim", r"layer 0 has weights \(64, 50\)"),
    ("actions", "gives 8 actions, expected 12"),
    ("policy_dt", "policy_dt 0.01, this code uses 0.02"),
])
def test_a_corrupt_locomotion_policy_is_refused_with_the_reason(tmp_path, damage, message):
    path = tmp_path / "policy.npz"
    if damage == "text":
        path.write_text("not a policy")
    elif damage == "truncated":
        _policy_file(path)
        path.write_bytes(path.read_bytes()[:300])
    elif damage == "no_bias":
        _policy_file(path)
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files if k != "b1"}
        np.savez(path, **arrays)
    elif damage == "obs_dim":
        _policy_file(path, layers=((64, 50), (ACTION_DIM, 64)))
    elif damage == "actions":
        _policy_file(path, layers=((64, OBS_DIM), (8, 64)))
    else:
        _policy_file(path, policy_dt=np.float32(0.01))
    with pytest.raises(CorruptFileError, match=message) as err:
        SpotPlayground(base_controller="learned", obs_mode="state", locomotion_policy=str(path))
    assert str(path) in str(err.value) and "sg_bench.locomotion.export" in str(err.value)


def test_the_base_controller_steps_the_physics():
    """SpotEnv advances time only through its controller's `step_physics` (the learned legs' 50 Hz loop)."""
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    calls = []
    step_physics = env.base.step_physics
    env.base.step_physics = lambda m, d, n: (calls.append(n), step_physics(m, d, n))
    t0 = env.data.time
    env.step(action(env))
    assert calls == [env.n_substeps] and env.data.time == pytest.approx(t0 + 1 / env.control_hz)


def test_one_source_of_spot_speed_limits():
    """The env's action scale, the locomotion commands and the expert's normalisation use one set of limits."""
    import sg_bench.envs.experts.spot as spot_expert
    import sg_bench.envs.spot.base as spot_env
    import sg_bench.locomotion.env as loco

    assert spot_env.BASE_LIMITS is BASE_LIMITS and loco.BASE_LIMITS is BASE_LIMITS
    assert not hasattr(loco, "COMMAND_LIMITS")
    np.testing.assert_array_equal(BASE_LIMITS, [MAX_SPEED, MAX_SPEED, MAX_YAW_RATE])
    assert spot_expert.MAX_SPEED is MAX_SPEED
    assert "/ 0.8" not in inspect.getsource(spot_expert), "the expert normalises by MAX_SPEED, not a literal"


def test_smoothed_mode_signal():
    raw = np.array([0] * 5 + [1] * 6 + [0] * 5)
    m = smoothed_mode(raw)
    assert m.shape == raw.shape and m.dtype == np.float32
    np.testing.assert_allclose(m[5], 0.5, atol=0.01)  # sigmoid(0) at the switch into manipulation
    np.testing.assert_allclose(m[11], 0.5, atol=0.01)  # and back
    assert np.all(np.diff(m[:8]) > 0) and np.all(np.diff(m[9:]) < 0.01)
    assert ((m > MODE_THRESHOLD) == (raw == 1))[np.r_[0:5, 6:11, 12:16]].all()
    np.testing.assert_allclose(smoothed_mode(np.ones(4)), 1.0)
    with pytest.raises(ValueError, match="0 .* or 1"):
        smoothed_mode([0, 0.5, 1])


def test_manipulation_mode_holds_the_base_against_a_push():
    """A 200 N shove for 1 s moves a velocity-only base 10 cm; the held base stays within 3 cm and comes back."""
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    body = env.model.body("spot/body").id
    env.data.xfrc_applied[body, 1] = 200.0
    for _ in range(10):
        env.step(action(env, mode=1.0))
    pushed = env.base.pose(env.data)[1]
    assert 0.0 < pushed < 0.03
    env.data.xfrc_applied[body] = 0.0
    for _ in range(10):
        env.step(action(env, mode=1.0))
    assert abs(env.base.pose(env.data)[1]) < 0.25 * pushed


def test_arm_targets_move_at_most_the_arm_speed():
    """A target across the range is approached at `ARM_MAX_SPEED` per joint; a near one is taken at once."""
    env = SpotPlayground(obs_mode="state")
    env.reset(seed=0)
    start = env.data.ctrl[env.arm_act].copy()
    target = start.copy()
    target[1], target[3] = -1.0, start[3] + 0.1
    step = ARM_MAX_SPEED / env.control_hz
    env.step(action(env, arm=target, mode=1.0))
    moved = env.data.ctrl[env.arm_act] - start
    np.testing.assert_allclose(moved, [0, np.sign(target[1] - start[1]) * step, 0, 0.1, 0, 0], atol=1e-6)  # float32
    for _ in range(int(np.ceil(abs(target[1] - start[1]) / step)) - 1):
        env.step(action(env, arm=target, mode=1.0))
    np.testing.assert_allclose(env.data.ctrl[env.arm_act], target, atol=1e-6)


def _random_episode(env, seed: int, steps: int = 150) -> list[tuple[bool, bool, float]]:
    """(truncated, sim_unstable, time) after each step of uniform random actions."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        _, _, _, truncated, info = env.step(rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32))
        out.append((truncated, bool(info.get("sim_unstable")), env.data.time))
        if truncated:
            break
    return out


def test_random_actions_keep_the_physics_stable_and_an_instability_truncates(monkeypatch):
    """Uniform random in-range actions: the arm's speed limit keeps MuJoCo from resetting a diverging simulation.
    Without it (the limit lifted) the wrist is slammed into the body: the env then puts back the state of before
    the step, warns, and truncates with ``info["sim_unstable"]`` rather than running on from MuJoCo's reset."""
    env = SpotPlayground(obs_mode="state")
    for seed in (0, 1):
        steps = _random_episode(env, seed)
        assert len(steps) == 150 and not any(t or u for t, u, _ in steps)
        np.testing.assert_allclose([s[2] for s in steps], 0.1 * np.arange(1, 151), atol=1e-6)  # never reset
    monkeypatch.setattr(spot_base, "ARM_MAX_SPEED", 1e9)
    with pytest.warns(RuntimeWarning, match="physics went unstable"):
        unstable = [_random_episode(env, seed) for seed in (0, 1, 2)]
    ended = [ep for ep in unstable if ep[-1][1]]
    assert ended, "without the speed limit, random actions drive the simulation unstable"
    for ep in ended:
        truncated, flag, time = ep[-1]
        assert truncated and flag and time == pytest.approx(0.1 * (len(ep) - 1), abs=1e-6)  # the state before
        assert not any(u for _, u, _ in ep[:-1])
