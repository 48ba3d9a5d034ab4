"""Scripted experts for the Spot tasks: base navigation in locomotion mode, arm IK in manipulation mode.

Experts record the raw mode they command (1 manipulation, 0 locomotion); `smoothed_mode` turns the record into
the supplement's training target. Arm motions are joint-space interpolations towards IK solutions, at most
`arm_speed` rad/s per joint.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from sg_bench.envs.robots.spot import ARM_JOINTS as ARM_JOINT_NAMES
from sg_bench.envs.robots.spot import ARM_STOW
from sg_bench.envs.tabletop.base import rotation_error

ARM_READY = np.array([0.0, -1.0, 1.8, 0.0, 0.8, 0.0])  # unfolded in front of the body: a good IK seed

DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # gripper x axis pointing down


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


class SpotExpert:
    arm_speed = 1.5  # rad/s
    kp_base, kp_yaw = 1.5, 2.0

    def __init__(self, env):
        self.env = env
        self._script: Iterator[np.ndarray] | None = None
        self.modes: list[int] = []

    def reset(self) -> None:
        self.modes = []
        self.arm_target = ARM_STOW.copy()
        self.gripper = 1.0
        self._script = self.script()

    def act(self, obs=None, info=None) -> np.ndarray:
        if self._script is None:
            self.reset()
        try:
            a = next(self._script)
        except StopIteration:
            a = self._action(mode=1)
        self.modes.append(int(a[10] > 0.5))
        return a

    def _action(self, base=(0.0, 0.0, 0.0), mode: int = 0) -> np.ndarray:
        return np.concatenate([base, self.arm_target, [self.gripper, float(mode)]]).astype(np.float32)

    # ------------------------------------------------------------ base
    def walk_to(self, xy, yaw: float, tol: float = 0.04, yaw_tol: float = 0.05, max_steps: int = 200):
        """Turn towards the goal, walk, and turn to `yaw` (locomotion mode)."""
        env = self.env
        for _ in range(max_steps):
            x, y, th = env.base.pose(env.data)
            d = np.asarray(xy) - [x, y]
            dist = np.linalg.norm(d)
            if dist < tol and abs(wrap(yaw - th)) < yaw_tol:
                return
            heading = np.arctan2(d[1], d[0]) if dist > 0.15 else yaw
            c, s = np.cos(th), np.sin(th)
            local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
            v = np.clip(self.kp_base * local / [0.8, 0.8], -1, 1) if abs(wrap(heading - th)) < 0.6 else np.zeros(2)
            w = np.clip(self.kp_yaw * wrap(heading - th), -1, 1)
            yield self._action(base=(v[0], v[1], w), mode=0)

    # ------------------------------------------------------------- arm
    def arm_ik(self, pos, rot=DOWN, iters: int = 200) -> np.ndarray:
        """Arm joints putting the grip site at `pos` with orientation `rot` (world frame, current base pose).

        Damped least squares from two seeds (the current arm and an unfolded ready pose); the better wins.
        """
        best, best_err = None, np.inf
        for seed in (self.env.data.qpos[self.env.arm_qpos].copy(), ARM_READY):
            q, err = self._ik_from(np.asarray(pos, float), rot, seed, iters)
            if err < best_err:
                best, best_err = q, err
        return best

    def _ik_from(self, pos, rot, q, iters):
        env, m = self.env, self.env.model
        d = mujoco.MjData(m)
        d.qpos[:] = env.data.qpos
        site = m.site("spot/grip").id
        dofs = m.jnt_dofadr[[m.joint("spot/" + j).id for j in ARM_JOINT_NAMES]]
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        q = q.copy()
        err = np.full(6, np.inf)
        for _ in range(iters):
            d.qpos[env.arm_qpos] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err = np.concatenate([pos - d.site_xpos[site], 0.3 * rotation_error(rot, d.site_xmat[site])])
            if np.linalg.norm(err) < 1e-4:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            jac = np.vstack([jacp[:, dofs], 0.3 * jacr[:, dofs]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(6), err)
            q = np.clip(q + np.clip(dq, -0.3, 0.3), env.arm_range[:, 0], env.arm_range[:, 1])
        return q, float(np.linalg.norm(err))

    def move_arm(self, q_goal, tol: float = 0.03, max_steps: int = 60, settle: int = 3):
        env = self.env
        step = self.arm_speed / env.control_hz
        for _ in range(max_steps):
            delta = q_goal - self.arm_target
            self.arm_target = self.arm_target + np.clip(delta, -step, step)
            yield self._action(mode=1)
            if np.max(np.abs(q_goal - env.data.qpos[env.arm_qpos])) < tol:
                break
        for _ in range(settle):
            yield self._action(mode=1)

    def set_gripper(self, value: float, steps: int = 5):
        """Ramp the gripper command to `value` over `steps` (a slammed finger launches what it hits)."""
        start = self.gripper
        for k in range(1, steps + 1):
            self.gripper = start + (value - start) * k / steps
            yield self._action(mode=1)

    def world_point(self, local_xy, z) -> np.ndarray:
        x, y, th = self.env.base.pose(self.env.data)
        c, s = np.cos(th), np.sin(th)
        return np.array([x + c * local_xy[0] - s * local_xy[1], y + s * local_xy[0] + c * local_xy[1], z])


JAW_GAP = 0.012  # fixed jaw this far beside the box face before closing (flush, it lands on the box)
JAW_TOL = 0.005  # rad per arm joint before closing


class ThrowTrashExpert(SpotExpert):
    reach = 0.8  # how far in front of the body centre the gripper works

    def approach_box(self):
        env = self.env
        box = env.data.body("box").xpos[:2].copy()
        here = env.base.pose(env.data)[:2]
        yaw = np.arctan2(box[1] - here[1], box[0] - here[0])
        yield from self.walk_to(box - self.reach * np.array([np.cos(yaw), np.sin(yaw)]), yaw)

    def script(self):
        env = self.env
        from sg_bench.envs.spot.throw_trash import BOX_HALF, CAN_HEIGHT

        for _attempt in range(3):  # a missed grasp is retried from a fresh approach, as a teleoperator would
            yield from self.approach_box()
            box = env.data.body("box").xpos.copy()
            q = env.data.body("box").xquat
            _, _, th = env.base.pose(env.data)
            box_yaw = th + (wrap(2 * np.arctan2(q[3], q[0]) - th) + np.pi / 4) % (np.pi / 2) - np.pi / 4
            rot = rot_z(box_yaw) @ DOWN  # the jaws close across the box face nearest the heading
            jaw = box + [0, 0, BOX_HALF] - (BOX_HALF + JAW_GAP) * rot[:, 2]  # fixed jaw just beside that face
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw + [0, 0, BOX_HALF + 0.15], rot))
            yield from self.move_arm(self.arm_ik(jaw, rot), tol=JAW_TOL, settle=5)
            yield from self.set_gripper(1.0, steps=10)
            if env.grasp is None or env.grasp.held == "box":
                break
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw + [0, 0, BOX_HALF + 0.25], rot))
        yield from self.move_arm(self.arm_ik(self.world_point([0.6, 0.0], 0.7)))
        can = env.data.body("trash_can").xpos[:2].copy()
        here = env.base.pose(env.data)[:2]
        yaw = np.arctan2(can[1] - here[1], can[0] - here[0])
        yield from self.walk_to(can - 0.75 * np.array([np.cos(yaw), np.sin(yaw)]), yaw)
        top = np.array([*env.data.body("trash_can").xpos[:2], CAN_HEIGHT + 0.2])
        yield from self.move_arm(self.arm_ik(top))
        yield from self.set_gripper(-1.0, steps=8)
        yield from self.move_arm(ARM_STOW, max_steps=30)


def _experts():
    from sg_bench.envs.spot.throw_trash import ThrowTrashEnv

    return {ThrowTrashEnv: ThrowTrashExpert}


SPOT_EXPERTS = _experts()
