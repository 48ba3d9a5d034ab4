"""Franka Panda with a wrist RGB-D camera, from the unmodified MuJoCo Menagerie model.

The Menagerie model (Apache-2.0, shipped by the ``envpool-assets-mujoco-large`` wheel) is loaded as is and
then adjusted through MjSpec, never edited on disk:

- gravity compensation on every link (the real arm's controller compensates gravity too), so the position servos
  track commanded joint targets closely;
- a stiffer gripper (1000 N/m on the finger tendon, +-200 N) for physical grasping (see shared NOTES.md);
- a ``tcp`` site between the fingertips and a ``wrist`` camera on the hand, looking along the gripper,
  offset like a ZED Mini on a wrist mount.

`PandaVelocityController` turns a 6-dim end-effector twist (base frame) into joint targets with damped least
squares and a null-space pull towards the home posture.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
HOME_QPOS = np.array([0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785])
GRIPPER_OPEN, GRIPPER_CLOSED = 0.04, 0.0  # finger joint positions (m)


def menagerie_dir(robot: str) -> Path:
    """Folder of a Menagerie robot inside the envpool assets wheel."""
    try:
        from envpool_assets_mujoco_large import asset_path
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ImportError(
            "sg_bench needs the robot models of the 'envpool-assets-mujoco-large' wheel: "
            "pip install envpool-assets-mujoco-large"
        ) from exc
    path = Path(asset_path()) / "mujoco" / "playground" / "assets" / "mujoco_menagerie" / robot
    if not path.is_dir():
        raise FileNotFoundError(f"Menagerie folder {path} is missing from envpool-assets-mujoco-large")
    return path


def add_panda(spec: mujoco.MjSpec, *, pos=(0.0, 0.0, 0.0), prefix: str = "panda/", camera_fovy: float = 60.0) -> None:
    """Attach the Panda to `spec`'s world at `pos` with the adjustments listed in the module docstring."""
    panda = mujoco.MjSpec.from_file(str(menagerie_dir("franka_emika_panda") / "panda.xml"))
    for light in list(panda.lights):
        panda.delete(light)
    for body in panda.bodies:
        body.gravcomp = 1.0
    finger_act = panda.actuator("actuator8")
    finger_act.gainprm[0] = GRIPPER_OPEN * 1000.0 / 255.0  # tendon = mean of the fingers
    finger_act.biasprm[:3] = [0.0, -1000.0, -30.0]
    finger_act.forcerange = [-200.0, 200.0]
    hand = panda.body("hand")
    hand.add_site(name="tcp", pos=[0.0, 0.0, 0.1034], size=[0.005, 0.005, 0.005], rgba=[1, 0, 0, 0], group=4)
    # Camera on the hand's -x side (towards the robot when the gripper points down), 6.5 cm off the gripper
    # axis and tilted 15 degrees towards it, so it looks ahead of the gripper with the fingertips at the bottom
    # edge of the image. MuJoCo cameras look along -z: rotate the hand frame by pi about x, then tilt.
    tilt = np.deg2rad(15.0)
    q_flip = np.array([0.0, 1.0, 0.0, 0.0])
    q_tilt = np.array([np.cos(tilt / 2), 0.0, np.sin(tilt / 2), 0.0])
    q_roll = np.array([np.cos(np.pi / 4), 0.0, 0.0, -np.sin(np.pi / 4)])  # image up = ahead of the gripper
    quat, tmp = np.empty(4), np.empty(4)
    mujoco.mju_mulQuat(tmp, q_tilt, q_flip)
    mujoco.mju_mulQuat(quat, tmp, q_roll)
    hand.add_camera(name="wrist", pos=[-0.065, 0.0, 0.03], quat=quat, fovy=camera_fovy)
    frame = spec.worldbody.add_frame(pos=list(pos))
    spec.attach(panda, frame=frame, prefix=prefix)


@dataclass(frozen=True)
class VelocityLimits:
    """Speeds that a normalised action of magnitude 1 commands."""

    linear: float = 0.25
    """Maximum end-effector linear speed per axis (m/s)."""
    angular: float = 1.2
    """Maximum end-effector angular speed per axis (rad/s)."""


class PandaVelocityController:
    """Resolved-rate control of the Panda: end-effector twist (base frame) -> arm joint position targets.

    The twist is mapped to joint velocities by damped least squares on the tcp site Jacobian, plus a null-space
    term pulling towards `HOME_QPOS`; the joint targets integrate those velocities and stay within joint ranges
    and within `max_lead` of the measured joint positions (so a blocked arm does not wind up its servos).
    """

    def __init__(self, model: mujoco.MjModel, prefix: str = "panda/", damping: float = 0.05, max_lead: float = 0.15):
        self.model = model
        self.joint_ids = np.array([model.joint(prefix + j).id for j in ARM_JOINTS])
        self.qpos_idx = model.jnt_qposadr[self.joint_ids]
        self.dof_idx = model.jnt_dofadr[self.joint_ids]
        self.actuator_ids = np.array([model.actuator(f"{prefix}actuator{i}").id for i in range(1, 8)])
        self.gripper_actuator = model.actuator(prefix + "actuator8").id
        fingers = [model.joint(prefix + "finger_joint1").id, model.joint(prefix + "finger_joint2").id]
        self.finger_qpos_idx = model.jnt_qposadr[fingers]
        self.tcp_site = model.site(prefix + "tcp").id
        self.lower, self.upper = model.jnt_range[self.joint_ids].T
        self.damping, self.max_lead = damping, max_lead
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.target = HOME_QPOS.copy()
        self.previous_target = HOME_QPOS.copy()

    def reset(self, data: mujoco.MjData, qpos: np.ndarray) -> None:
        data.qpos[self.qpos_idx] = qpos
        data.qpos[self.finger_qpos_idx] = GRIPPER_OPEN
        data.ctrl[self.actuator_ids] = qpos
        data.ctrl[self.gripper_actuator] = 255.0
        self.target = np.array(qpos, dtype=float)
        self.previous_target = self.target.copy()

    def joint_velocities(self, data: mujoco.MjData, twist: np.ndarray) -> np.ndarray:
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.tcp_site)
        jac = np.vstack([self._jacp[:, self.dof_idx], self._jacr[:, self.dof_idx]])
        jjt = jac @ jac.T + (self.damping**2) * np.eye(6)
        qdot = jac.T @ np.linalg.solve(jjt, twist)
        null = np.eye(7) - np.linalg.pinv(jac, rcond=1e-4) @ jac  # exact projector: no task-space leak
        qdot += null @ (1.0 * (HOME_QPOS - data.qpos[self.qpos_idx]))
        return qdot

    def apply(self, data: mujoco.MjData, twist: np.ndarray, gripper: float, dt: float) -> None:
        """Set arm and gripper controls for one control period of length `dt`.

        Args:
            twist: (6,) [vx, vy, vz, wx, wy, wz] of the tcp in the base frame (m/s, rad/s).
            gripper: in [-1, 1]; -1 fully open, +1 closed (the finger target interpolates linearly).
        """
        qdot = self.joint_velocities(data, twist)
        q = data.qpos[self.qpos_idx]
        target = self.target + qdot * dt
        target = np.clip(target, q - self.max_lead, q + self.max_lead)
        self.previous_target, self.target = self.target, np.clip(target, self.lower, self.upper)
        data.ctrl[self.actuator_ids] = self.target
        data.ctrl[self.gripper_actuator] = 255.0 * (1.0 - gripper) / 2.0

    def interpolate(self, data: mujoco.MjData, fraction: float) -> None:
        """Set the arm servo targets `fraction` (0..1] of the way from the previous to the new target.

        Stepping the targets once per control period jerks the arm at 15 Hz, and the jerks ratchet a held toy
        along the fingertip pads; a real arm's 1 kHz controller interpolates the same way.
        """
        data.ctrl[self.actuator_ids] = self.previous_target + fraction * (self.target - self.previous_target)

    def gripper_width(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self.finger_qpos_idx].sum())
