"""The wrist-camera Franka tabletop suite: table, robot, lighting and 15 Hz end-effector velocity control.

World frame = robot base frame: the Panda's base sits at the origin on the table top (z = 0), +x points
away from the robot. The wrist RGB-D camera is the only observation camera; ``overview`` is a fixed camera
used by ``render()`` only (for people, never for policies).

Action (7,), each in [-1, 1]:
    0-2  tcp linear velocity (vx, vy, vz) in the base frame, times `VelocityLimits.linear` (0.25 m/s)
    3-5  tcp angular velocity (wx, wy, wz) in the base frame, times `VelocityLimits.angular` (1.2 rad/s)
    6    gripper: -1 fully open ... +1 fully closed (finger position target interpolates linearly)
Proprio (22,): arm joint positions (7), arm joint velocities (7), gripper width (1), tcp position (3),
tcp orientation quaternion wxyz (4).
"""

from __future__ import annotations

import mujoco
import numpy as np
from gymnasium import spaces

from sg_bench.envs.base import MujocoTaskEnv
from sg_bench.envs.robots.panda import HOME_QPOS, PandaVelocityController, VelocityLimits, add_panda
from sg_bench.errors import ConfigError

TABLE_HALF = np.array([0.6, 0.75])  # table half extents around (0.45, 0)
TABLE_CENTER_X = 0.45
# Gripper pointing straight down, fingers closing along world y.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


class TabletopEnv(MujocoTaskEnv):
    """Base of the Franka tabletop tasks; subclasses add objects in ``_build_task`` and place them."""

    camera_names = ("wrist",)
    camera_model_names = {"wrist": "panda/wrist"}
    overview_camera = "overview"
    start_tcp = np.array([0.38, 0.0, 0.52])
    """Where the tcp starts each episode (looking straight down)."""
    limits = VelocityLimits()
    ROBOT_VISUALS = ("collision", "visual")

    def __init__(self, *, robot_visual: str = "collision", **kwargs):
        """`robot_visual`: draw the Panda's ``"collision"`` meshes (default; faster to render on CPU, and
        the wrist camera sees little of the robot) or its detailed ``"visual"`` meshes."""
        if robot_visual not in self.ROBOT_VISUALS:
            raise ConfigError(f"robot_visual={robot_visual!r} is not supported; choose one of {self.ROBOT_VISUALS}")
        self.robot_visual = robot_visual
        super().__init__(**kwargs)

    def _configure_renderer(self, renderer) -> None:
        if self.robot_visual == "collision":
            renderer.set_visible_groups({2: False, 3: True})

    def _build(self, spec: mujoco.MjSpec) -> None:
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        # RK4: with the (implicit)fast and Euler integrators a held toy creeps along the fingertip pads while the
        # arm moves (a discretisation artefact that shrinks with the timestep); RK4 holds it still.
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
        spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
        spec.visual.headlight.specular = [0.0, 0.0, 0.0]
        spec.visual.quality.shadowsize = 0
        spec.stat.extent = 2.0
        spec.stat.center = [0.45, 0.0, 0.2]
        spec.visual.map.znear = 0.005
        spec.worldbody.add_light(name="sun", pos=[0.4, 0.0, 2.0], dir=[0.0, 0.0, -1.0],
                                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, diffuse=[0.5, 0.5, 0.5],
                                 castshadow=False)
        spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[TABLE_HALF[0], TABLE_HALF[1], 0.02],
                                pos=[TABLE_CENTER_X, 0.0, -0.02], rgba=[0.62, 0.6, 0.56, 1.0],
                                friction=[1.0, 0.01, 0.001])
        spec.worldbody.add_camera(name="overview", pos=[1.45, 0.0, 0.95], xyaxes=[0.0, 1.0, 0.0, -0.55, 0.0, 0.83],
                                  fovy=55)
        add_panda(spec)
        self._build_task(spec)

    def _build_task(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def _setup(self) -> None:
        self.controller = PandaVelocityController(self.model)
        self._start_qpos = self.solve_ik(self.start_tcp, DOWN)

    def _make_action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (7,), np.float32)

    def _action_doc(self) -> str:
        return ("7 values in [-1, 1] (values outside are clipped): tcp linear velocity xyz, tcp angular velocity xyz "
                "(base frame), gripper")

    # --------------------------------------------------------------- robot
    def solve_ik(self, pos, rot, q0=HOME_QPOS, iters: int = 200) -> np.ndarray:
        """Arm joint positions that put the tcp at `pos` with orientation `rot` (kinematics only)."""
        data = mujoco.MjData(self.model)
        ctrl = PandaVelocityController(self.model)
        data.qpos[ctrl.qpos_idx] = q0
        for _ in range(iters):
            mujoco.mj_kinematics(self.model, data)
            mujoco.mj_comPos(self.model, data)
            err = np.concatenate([pos - data.site_xpos[ctrl.tcp_site],
                                  rotation_error(rot, data.site_xmat[ctrl.tcp_site])])
            if np.linalg.norm(err) < 1e-6:
                break
            q = data.qpos[ctrl.qpos_idx] + ctrl.joint_velocities(data, err)
            data.qpos[ctrl.qpos_idx] = np.clip(q, ctrl.lower, ctrl.upper)
        return data.qpos[ctrl.qpos_idx].copy()

    def _reset_robot(self) -> None:
        self.controller.reset(self.data, self._start_qpos)

    def _apply_action(self, action: np.ndarray) -> None:
        twist = np.concatenate([action[:3] * self.limits.linear, action[3:6] * self.limits.angular])
        self.controller.apply(self.data, twist, float(action[6]), 1.0 / self.control_hz)

    def _simulate(self) -> None:
        n = self.n_substeps
        for i in range(1, n + 1):
            self.controller.interpolate(self.data, i / n)
            mujoco.mj_step(self.model, self.data)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        sid = self.controller.tcp_site
        return self.data.site_xpos[sid].copy(), self.data.site_xmat[sid].reshape(3, 3).copy()

    def grip_position(self) -> np.ndarray:
        return self.data.site_xpos[self.controller.tcp_site].copy()

    def gripper_width(self) -> float:
        return self.controller.gripper_width(self.data)

    def _proprio_parts(self) -> list[tuple[str, np.ndarray]]:
        ctrl = self.controller
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[ctrl.tcp_site])
        return [("joint_pos", self.data.qpos[ctrl.qpos_idx]), ("joint_vel", self.data.qvel[ctrl.dof_idx]),
                ("gripper_width", np.array([ctrl.gripper_width(self.data)])),
                ("tcp_pos", self.data.site_xpos[ctrl.tcp_site].copy()), ("tcp_quat", quat)]

    # ------------------------------------------------------------- helpers
    def holding(self, body: str) -> bool:
        """Both fingers touch the object's geoms (and the gripper is not fully open)."""
        left, right = self.model.body("panda/left_finger").id, self.model.body("panda/right_finger").id
        bid = self.model.body(body).id
        touch = set()
        for c in self.data.contact[: self.data.ncon]:
            b1, b2 = self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]
            for finger in (left, right):
                if {b1, b2} == {finger, bid}:
                    touch.add(finger)
        return len(touch) == 2

    def is_lifted(self, body: str, height: float = 0.05) -> bool:
        return bool(self.holding(body) and self.data.body(body).xpos[2] > height)

    def _sample_xy(self, low, high, avoid=(), min_dist: float = 0.0, tries: int = 100) -> np.ndarray:
        """Uniform xy in the box [low, high] at least `min_dist` from every point in `avoid`."""
        for _ in range(tries):
            xy = self.np_random.uniform(low, high)
            if all(np.linalg.norm(xy - np.asarray(a)[:2]) >= min_dist for a in avoid):
                return xy
        raise RuntimeError(f"could not place an object in {low}..{high} {min_dist} m away from {avoid}")


def rotation_error(target: np.ndarray, current) -> np.ndarray:
    """Axis-angle vector (3,) that rotates `current` (3x3 or flat 9) onto `target`, in the world frame."""
    cur = np.asarray(current).reshape(3, 3)
    err = target @ cur.T
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, err.ravel())
    if quat[0] < 0:
        quat = -quat
    vec = np.empty(3)
    mujoco.mju_quat2Vel(vec, quat, 1.0)
    return vec
