"""SpotEnv: the base of the Spot mobile-manipulation tasks (rooms, cameras, mode-masked control).

World frame = the odometry frame at reset: the robot starts at the origin facing +x, and every camera's
extrinsics are given in that frame.

Action (11,):
    0-2   base velocity command (vx, vy, wz) in the body frame, in [-1, 1] x `BASE_LIMITS` (0.8 m/s, 0.8 m/s,
          1.0 rad/s); the planar part is scaled down to at most `MAX_SPEED` (0.8 m/s) in norm, keeping its direction
    3-8   arm joint position targets (rad, within the joint ranges: sh0, sh1, el0, el1, wr0, wr1); the arm's
          servo targets move toward them at most `ARM_MAX_SPEED` (3 rad/s) per joint, as the real arm's
          trajectory generator does (a jump across the range would slam the arm into the body)
    9     gripper: -1 open ... +1 closed
    10    mode: > 0.5 manipulation (base held still, arm and gripper follow the action), otherwise
          locomotion (arm and gripper frozen at their last targets, base follows the command)
Proprio (26,): arm joints (6), gripper (1), base velocity (3, body frame), odometry pose (x, y, yaw) (3),
leg joints (12), mode flag (1); with ``grip_in_proprio=True`` (29,): the grip point's position in the world frame
(3) after them, as the real robot's frame tree reports its hand in the odometry frame.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
from gymnasium import spaces

from sg_bench.envs.base import MujocoTaskEnv
from sg_bench.envs.robots.base_controllers import make_base_controller
from sg_bench.envs.robots.spot import (
    ARM_JOINTS,
    ARM_STOW,
    BASE_LIMITS,
    BASES,
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    LEG_JOINTS,
    LEG_STANCE,
    MAX_SPEED,
    MODE_THRESHOLD,
    AssistedGrasp,
    add_spot,
    clip_norm,
    jaws_touching,
)
from sg_bench.envs.robots.spot_legs import SHIPPED_POLICY, LocomotionPolicy
from sg_bench.errors import ConfigError

GRASP_MODES = ("assisted", "physical")
STATE_FRAMES = ("world", "body")
ARM_MAX_SPEED = 3.0
"""rad/s: how fast the arm's servo targets may move (the experts move them at most 1.5 rad/s). Without it an
in-range action that jumps the targets across the range drove the wrist into the body hard enough for MuJoCo to
find a huge acceleration and reset the state: in 9 of 10 ThrowTrash and 8 of 10 HeatUpTea episodes of uniform
random actions, none with the limit (`python benchmarks/physics_stability.py`)."""
ROBOT_VISUALS = ("collision", "visual")


def add_room(spec: mujoco.MjSpec, x: tuple[float, float], y: tuple[float, float], height: float = 0.8) -> None:
    """Four light walls around the rectangle `x` by `y` (low, so the overview camera sees in)."""
    (x0, x1), (y0, y1) = x, y
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2
    for k, (px, py, sx, sy) in enumerate([(x1, cy, 0.05, hy), (x0, cy, 0.05, hy), (cx, y1, hx, 0.05),
                                          (cx, y0, hx, 0.05)]):
        spec.worldbody.add_geom(name=f"wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx, sy, height / 2],
                                pos=[px, py, height / 2], rgba=[0.85, 0.83, 0.78, 1])


class SpotEnv(MujocoTaskEnv):
    """Base of the Spot tasks. Subclasses add the room in ``_build_room`` and list graspable bodies.

    Args (besides `MujocoTaskEnv`'s):
        base_controller: ``"holonomic"`` (default) or ``"learned"`` (the legs walked by the PPO policy).
        grasp_mode: ``"assisted"`` (weld on a two-jaw touch) or ``"physical"``.
        robot_visual: draw Spot's ``"collision"`` meshes (fast) or its ``"visual"`` ones.
        locomotion_policy: path of an exported ``.npz`` policy for the learned base (default: the shipped
            `SHIPPED_POLICY`); checked at construction (a missing or unusable file is refused with the reason).
        grip_in_proprio: append the grip point's world position to the proprioception (part ``grip``): the
            arm's reach without forward kinematics from the joints, as the Franka's ``tcp_pos`` gives it.
        state_frame: the frame of the object poses in ``obs_mode="state"``'s privileged ``state``: ``"world"``
            (the odometry frame at reset, the default) or ``"body"`` (the robot's base frame: positions relative to
            the base, turned by its yaw; orientations turned by it too). The task's own extras after the poses (a
            door's angle) do not depend on the frame; the grasp points do.
        grasp_points_in_state: append to that ``state`` the positions of what the arm grasps where it is not an
            object's origin (HeatUpTea's door handle; `grasp_points`), in the state's frame, after the extras, as
            the field's state observations give a grasp target beside the object poses.
    """

    camera_names = ("front", "hand")
    camera_model_names = {"front": "spot/front", "hand": "spot/hand"}
    overview_camera = "overview"
    control_hz = 10.0
    physics_timestep = 0.002
    graspable: tuple[str, ...] = ()
    floor_half = 10.0  # m: half size of the floor plane (tasks with large rooms raise it)

    def __init__(self, *, base_controller: str = "holonomic", grasp_mode: str = "assisted",
                 robot_visual: str = "collision", locomotion_policy: str | os.PathLike | None = None,
                 grip_in_proprio: bool = False, state_frame: str = "world", grasp_points_in_state: bool = False,
                 **kwargs):
        if base_controller not in BASES:
            raise ConfigError(f"base_controller={base_controller!r} is not supported; choose one of {BASES}")
        if grasp_mode not in GRASP_MODES:
            raise ConfigError(f"grasp_mode={grasp_mode!r} is not supported; choose one of {GRASP_MODES}")
        if robot_visual not in ROBOT_VISUALS:
            raise ConfigError(f"robot_visual={robot_visual!r} is not supported; choose one of {ROBOT_VISUALS}")
        for name, flag in (("grip_in_proprio", grip_in_proprio), ("grasp_points_in_state", grasp_points_in_state)):
            if not isinstance(flag, bool):
                raise ConfigError(f"{name}={flag!r}: give True or False")
        self.grasp_points_in_state = grasp_points_in_state
        if state_frame not in STATE_FRAMES:
            raise ConfigError(f"state_frame={state_frame!r} is not supported; choose one of {STATE_FRAMES}")
        self.state_frame = state_frame
        self.base_name, self.grasp_mode, self.robot_visual = base_controller, grasp_mode, robot_visual
        self.grip_in_proprio = grip_in_proprio
        self._policy: LocomotionPolicy | None = None
        if locomotion_policy is not None and not isinstance(locomotion_policy, (str, os.PathLike)):
            raise ConfigError(f"locomotion_policy={locomotion_policy!r} must be the path of an exported .npz policy")
        if base_controller == "learned":  # load (and check) the policy before building anything
            self._policy = LocomotionPolicy(SHIPPED_POLICY if locomotion_policy is None else locomotion_policy)
        elif locomotion_policy is not None:
            raise ConfigError(f"locomotion_policy={locomotion_policy!r} drives only base_controller='learned'; "
                              "pass base_controller='learned' too, or drop locomotion_policy")
        super().__init__(**kwargs)

    # ------------------------------------------------------------------ build
    def _build(self, spec: mujoco.MjSpec) -> None:
        # The Menagerie Spot's own options: MjSpec.attach keeps the parent's, and with explicit Euler the stiff
        # gripper servo diverges in one step.
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 100.0
        spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
        spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
        spec.visual.headlight.specular = [0.0, 0.0, 0.0]
        spec.visual.quality.shadowsize = 0
        spec.visual.map.znear = 0.01
        spec.stat.extent = 6.0  # znear and zfar scale with it
        # The third size is the plane's render grid spacing: at 0.1 m the floor's grid quads took half of the
        # camera time (two thirds on HeatUpTeaLong's 29 m floor); at 1 m it costs nothing visible.
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                size=[self.floor_half, self.floor_half, 1.0],
                                rgba=[0.55, 0.52, 0.48, 1])
        spec.worldbody.add_camera(name="overview", pos=[-2.5, 0.0, 3.5], xyaxes=[0, -1, 0, 0.8, 0, 0.6], fovy=70)
        add_spot(spec, base=self.base_name)
        self._build_room(spec)
        if self.grasp_mode == "assisted":
            AssistedGrasp.add_welds(spec, list(self.graspable))

    def _build_room(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def _setup(self) -> None:
        m = self.model
        self.base = make_base_controller(self.base_name, m, policy=self._policy)
        self.arm_qpos = m.jnt_qposadr[[m.joint("spot/" + j).id for j in ARM_JOINTS]]
        self.leg_qpos = m.jnt_qposadr[[m.joint("spot/" + j).id for j in LEG_JOINTS]]
        self.arm_act = np.array([m.actuator("spot/" + j).id for j in ARM_JOINTS])
        self.leg_act = np.array([m.actuator("spot/" + j).id for j in LEG_JOINTS])
        self.gripper_act = m.actuator("spot/arm_f1x").id
        self.gripper_qpos = m.jnt_qposadr[m.joint("spot/arm_f1x").id]
        self.arm_range = m.jnt_range[[m.joint("spot/" + j).id for j in ARM_JOINTS]]
        self.grasp = AssistedGrasp(m, list(self.graspable)) if self.grasp_mode == "assisted" else None
        self._grip_site = m.site("spot/grip").id
        self.manipulating = False
        self.gripper_closing = True

    def _configure_renderer(self, renderer) -> None:
        if self.robot_visual == "collision":
            renderer.set_visible_groups({2: False, 3: True})

    # ------------------------------------------------------------- episode
    def _reset_robot(self) -> None:
        d = self.data
        self.base.reset(d, 0.0, 0.0, 0.0)
        d.qpos[self.leg_qpos] = LEG_STANCE
        d.ctrl[self.leg_act] = LEG_STANCE
        d.qpos[self.arm_qpos] = ARM_STOW
        d.ctrl[self.arm_act] = ARM_STOW
        d.qpos[self.gripper_qpos] = GRIPPER_CLOSED
        d.ctrl[self.gripper_act] = GRIPPER_CLOSED
        self.manipulating = False
        self.gripper_closing = True
        if self.grasp is not None:
            self.grasp.reset(d)

    # ------------------------------------------------------------- control
    def _simulate(self) -> None:
        # The base controller steps the physics: the learned legs run their policy at 50 Hz inside the step.
        self.base.step_physics(self.model, self.data, self.n_substeps)

    def _make_action_space(self) -> spaces.Box:
        low = np.concatenate([-np.ones(3), self.arm_range[:, 0], [-1.0, -0.5]]).astype(np.float32)
        high = np.concatenate([np.ones(3), self.arm_range[:, 1], [1.0, 1.5]]).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def _action_doc(self) -> str:
        return ("11 values: base vx, vy, wz in [-1, 1], 6 arm joint targets (rad; followed at most 3 rad/s), "
                "gripper in [-1, 1], mode in [-0.5, 1.5]; values outside the ranges are clipped")

    def _apply_action(self, action: np.ndarray) -> None:
        d = self.data
        self.manipulating = bool(action[10] > MODE_THRESHOLD)
        if self.manipulating:
            self.base.hold(d)
            now, step = d.ctrl[self.arm_act], ARM_MAX_SPEED / self.control_hz
            d.ctrl[self.arm_act] = now + np.clip(action[3:9] - now, -step, step)
            self.gripper_closing = bool(action[9] > 0.0)
            d.ctrl[self.gripper_act] = GRIPPER_OPEN + (GRIPPER_CLOSED - GRIPPER_OPEN) * (action[9] + 1.0) / 2.0
        else:  # arm and gripper keep their last targets
            vx, vy, wz = action[:3] * BASE_LIMITS
            vx, vy = clip_norm((vx, vy), MAX_SPEED)
            self.base.apply(d, vx, vy, wz)
        if self.grasp is not None:
            self.grasp.update(d, self.gripper_closing)

    def holding(self, name: str) -> bool:
        """Body `name` is in the gripper: welded (assisted grasp) or pinched by both jaws (physical grasp)."""
        if self.grasp is not None:
            return self.grasp.held == name
        m = self.model
        return jaws_touching(m, self.data, m.body(name).id, m.body("spot/arm_link_wr1").id,
                             m.body("spot/arm_link_fngr").id)

    def grip_position(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def grasp_points(self) -> np.ndarray:
        """(k, 3) world positions of what the arm grasps where it is not an object's origin (none here)."""
        return np.zeros((0, 3))

    def _to_state_frame(self, points: np.ndarray) -> np.ndarray:
        """World positions (k, 3) in the state's frame (``state_frame``)."""
        if self.state_frame == "world":
            return points
        x, y, yaw = self.base.pose(self.data)
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = points[:, 0] - x, points[:, 1] - y
        return np.stack([c * dx + s * dy, -s * dx + c * dy, points[:, 2]], 1)

    def _state_extras(self) -> np.ndarray:
        if not self.grasp_points_in_state:
            return super()._state_extras()
        return np.concatenate([super()._state_extras(), self._to_state_frame(self.grasp_points()).ravel()])

    def _state_vector(self) -> np.ndarray:
        state = super()._state_vector()
        if self.state_frame == "world":
            return state
        yaw = self.base.pose(self.data)[2]
        n = len(self._object_body_ids)
        poses = state[:7 * n].reshape(n, 7).astype(np.float64)
        poses[:, :3] = self._to_state_frame(poses[:, :3])
        turn = np.array([np.cos(-yaw / 2), 0.0, 0.0, np.sin(-yaw / 2)])  # about z by -yaw, (w, x, y, z)
        for q in poses[:, 3:]:
            mujoco.mju_mulQuat(q, turn, q.copy())
        return np.concatenate([poses.ravel(), state[7 * n:]]).astype(np.float32)

    def _proprio_parts(self) -> list[tuple[str, np.ndarray]]:
        d = self.data
        return [("arm", d.qpos[self.arm_qpos]), ("gripper", d.qpos[[self.gripper_qpos]]),
                ("base_velocity", self.base.velocity(d)), ("base_pose", self.base.pose(d)),
                ("legs", d.qpos[self.leg_qpos]), ("manipulating", np.array([float(self.manipulating)])),
                *([("grip", self.grip_position())] if self.grip_in_proprio else [])]
