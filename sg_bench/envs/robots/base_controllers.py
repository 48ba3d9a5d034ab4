"""Spot's base behind one `BaseController` interface: body-frame velocity commands in, the base's pose and
velocity out, and `step_physics`, through which the env advances the simulation (so a controller that acts
inside the control period, as the learned legs do, steps the physics itself).

- `HolonomicBase`: slide x, slide y and yaw hinge joints with velocity actuators; tracks commands exactly.
- `LearnedBase`: the free-floating legged robot walked by the numpy PPO policy (`spot_legs.LocomotionPolicy`).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from sg_bench.envs.robots.spot import BASES, LEG_STANCE, STANCE_HEIGHT
from sg_bench.envs.robots.spot_legs import SHIPPED_POLICY, LocomotionPolicy, SpotLegIO
from sg_bench.errors import ConfigError


class BaseController:
    """Interface of Spot's base. Commands are body-frame (vx m/s, vy m/s, wz rad/s); poses are (x, y, yaw)."""

    def reset(self, data: mujoco.MjData, x: float, y: float, yaw: float) -> None:
        raise NotImplementedError

    def apply(self, data: mujoco.MjData, vx: float, vy: float, wz: float) -> None:
        """Follow this velocity until the next command (locomotion mode)."""
        raise NotImplementedError

    def hold(self, data: mujoco.MjData) -> None:
        """Stay where the base was when holding began (manipulation mode)."""
        raise NotImplementedError

    def pose(self, data: mujoco.MjData) -> np.ndarray:
        raise NotImplementedError

    def velocity(self, data: mujoco.MjData) -> np.ndarray:
        """Body-frame (vx, vy, wz)."""
        raise NotImplementedError

    def step_physics(self, model: mujoco.MjModel, data: mujoco.MjData, n: int) -> None:
        """Advance the simulation by `n` physics steps (one control period); the default just integrates."""
        mujoco.mj_step(model, data, nstep=n)


class HolonomicBase(BaseController):
    """Planar base: body-frame (vx, vy, wz) -> world-frame joint velocity targets, tracked exactly."""

    hold_gain = 5.0  # 1/s: how hard `hold` pulls the base back to where it was told to stay

    def __init__(self, model: mujoco.MjModel, prefix: str = "spot/"):
        self.model = model
        self.qpos = model.jnt_qposadr[[model.joint(prefix + j).id for j in ("base_x", "base_y", "base_yaw")]]
        self.dof = model.jnt_dofadr[[model.joint(prefix + j).id for j in ("base_x", "base_y", "base_yaw")]]
        self.actuators = np.array([model.actuator(f"{prefix}{j}_vel").id for j in ("base_x", "base_y", "base_yaw")])
        self._held: np.ndarray | None = None

    def reset(self, data: mujoco.MjData, x: float, y: float, yaw: float) -> None:
        data.qpos[self.qpos] = [x, y, yaw]
        data.qvel[self.dof] = 0.0
        data.ctrl[self.actuators] = 0.0
        self._held = None

    def hold(self, data: mujoco.MjData) -> None:
        """Velocity servo plus a pull back to the held pose, so arm reaction forces do not make the base drift."""
        if self._held is None:
            self._held = data.qpos[self.qpos].copy()
        err = self._held - data.qpos[self.qpos]
        err[2] = (err[2] + np.pi) % (2 * np.pi) - np.pi
        data.ctrl[self.actuators] = self.hold_gain * err

    def pose(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.qpos].copy()

    def apply(self, data: mujoco.MjData, vx: float, vy: float, wz: float) -> None:
        self._held = None
        yaw = data.qpos[self.qpos[2]]
        c, s = np.cos(yaw), np.sin(yaw)
        data.ctrl[self.actuators] = [c * vx - s * vy, s * vx + c * vy, wz]

    def velocity(self, data: mujoco.MjData) -> np.ndarray:
        yaw = data.qpos[self.qpos[2]]
        c, s = np.cos(yaw), np.sin(yaw)
        vxw, vyw, wz = data.qvel[self.dof]
        return np.array([c * vxw + s * vyw, -s * vxw + c * vyw, wz])


class LearnedBase(BaseController):
    """The PPO locomotion policy walking the legged robot.

    `apply` / `hold` only set the body-frame velocity command; `step_physics` runs the policy every `decimation`
    physics steps (50 Hz) inside the control period to compute the leg targets from proprioception and that
    command. `hold` commands zero velocity plus a gentle pull back to the pose where holding began (within a
    dead band it commands exactly zero, which the policy learned as standing still).

    Args:
        policy: a loaded `LocomotionPolicy`, or the path of an exported ``.npz`` (default `SHIPPED_POLICY`).
    """

    hold_gain = 1.0  # 1/s
    hold_deadband = 0.02  # m (rad for yaw)
    hold_limit = np.array([0.2, 0.2, 0.3])

    def __init__(self, model: mujoco.MjModel, prefix: str = "spot/",
                 policy: LocomotionPolicy | str | Path | None = None):
        self.model = model
        self.io = SpotLegIO(model, prefix)
        self.policy = policy if isinstance(policy, LocomotionPolicy) else LocomotionPolicy(policy or SHIPPED_POLICY)
        self.decimation = self.io.decimation
        self.command = np.zeros(3)
        self.last_action = np.zeros(12)
        self._held: np.ndarray | None = None

    def reset(self, data: mujoco.MjData, x: float, y: float, yaw: float) -> None:
        io = self.io
        data.qpos[io.root_qpos: io.root_qpos + 3] = [x, y, STANCE_HEIGHT]
        data.qpos[io.root_qpos + 3: io.root_qpos + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        data.qvel[io.root_dof: io.root_dof + 6] = 0.0
        data.qpos[io.leg_qpos] = LEG_STANCE
        data.ctrl[io.leg_act] = LEG_STANCE
        self.command = np.zeros(3)
        self.last_action = np.zeros(12)
        self._held = None

    def hold(self, data: mujoco.MjData) -> None:
        if self._held is None:
            self._held = self.pose(data)
        x, y, yaw = self.pose(data)
        err = self._held - np.array([x, y, yaw])
        err[2] = (err[2] + np.pi) % (2 * np.pi) - np.pi
        c, s = np.cos(yaw), np.sin(yaw)
        body = np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2]])
        body[np.abs(body) < self.hold_deadband] = 0.0
        self.command = np.clip(self.hold_gain * body, -self.hold_limit, self.hold_limit)

    def pose(self, data: mujoco.MjData) -> np.ndarray:
        q = data.qpos[self.io.root_qpos: self.io.root_qpos + 7]
        w, qx, qy, qz = q[3:7]
        yaw = np.arctan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return np.array([q[0], q[1], yaw])

    def apply(self, data: mujoco.MjData, vx: float, vy: float, wz: float) -> None:
        self._held = None
        self.command = np.array([vx, vy, wz], dtype=np.float64)

    def control(self, data: mujoco.MjData) -> None:
        """One policy step: leg targets from the observation (every `decimation` physics steps)."""
        obs = self.io.observation(data, self.command, self.last_action)
        action = self.policy(obs)
        data.ctrl[self.io.leg_act] = self.io.targets(action)
        self.last_action = action

    def step_physics(self, model: mujoco.MjModel, data: mujoco.MjData, n: int) -> None:
        """The policy at its own rate (50 Hz) inside the control period, then any remainder of physics steps."""
        dec = self.decimation
        for _ in range(n // dec):
            self.control(data)
            mujoco.mj_step(model, data, nstep=dec)
        if n % dec:
            mujoco.mj_step(model, data, nstep=n % dec)

    def velocity(self, data: mujoco.MjData) -> np.ndarray:
        lin, ang = self.io.base_velocity(data)
        return np.array([lin[0], lin[1], ang[2]])


def make_base_controller(name: str, model: mujoco.MjModel, prefix: str = "spot/", *,
                         policy: LocomotionPolicy | str | Path | None = None) -> BaseController:
    """`name` is one of `BASES`; `policy` is the learned base's (see `LearnedBase`)."""
    if name == "holonomic":
        if policy is not None:
            raise ConfigError("a locomotion policy drives only base_controller='learned'; drop it or choose "
                              "base_controller='learned'")
        return HolonomicBase(model, prefix)
    if name == "learned":
        return LearnedBase(model, prefix, policy)
    raise ConfigError(f"base_controller={name!r} is not supported; choose one of {BASES}")
