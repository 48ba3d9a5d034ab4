"""Scripted experts for the tabletop tasks: a tcp pose servo driven by a per-task generator script.

Each script moves the wrist camera the way a person teleoperating would: it starts with an overview of the
table, goes down to the object it grasps (so the rest of the scene leaves the view), carries it at a low
height and only sees the goal again on arrival. Motion commands are P-control on the tcp pose, clipped to the
action limits, so a demo is a smooth velocity trajectory a policy can imitate.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from sg_bench.envs.tabletop.base import DOWN, TabletopEnv, rotation_error

OPEN, CLOSE = -1.0, 1.0


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class TabletopExpert:
    """Base of the tabletop experts. Subclasses write `script()` as a generator of actions."""

    kp_lin = 5.0  # 1/s
    kp_ang = 4.0  # 1/s
    grasp_steps = 8

    def __init__(self, env: TabletopEnv):
        self.env = env
        self._script: Iterator[np.ndarray] | None = None
        self.gripper = OPEN

    def reset(self) -> None:
        self.gripper = OPEN
        self._script = self.script()

    def act(self, obs=None, info=None) -> np.ndarray:
        if self._script is None:
            self.reset()
        try:
            return next(self._script)
        except StopIteration:
            return self._action(np.zeros(3), np.zeros(3))

    def script(self) -> Iterator[np.ndarray]:
        raise NotImplementedError

    # ----------------------------------------------------------- primitives
    def _action(self, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        lim = self.env.limits
        return np.concatenate([np.clip(v / lim.linear, -1, 1), np.clip(w / lim.angular, -1, 1), [self.gripper]]).astype(np.float32)

    def move_to(self, pos, rot=DOWN, tol: float = 0.008, ang_tol: float = 0.05, max_steps: int = 90,
                speed: float = 1.0) -> Iterator[np.ndarray]:
        """Servo the tcp to `pos`/`rot`; `speed` scales the velocity limit (1 = the action limit)."""
        pos = np.asarray(pos, dtype=float)
        for _ in range(max_steps):
            p, r = self.env.tcp_pose()
            dp, dr = pos - p, rotation_error(rot, r)
            if np.linalg.norm(dp) < tol and np.linalg.norm(dr) < ang_tol:
                return
            v = self.kp_lin * dp
            vmax = speed * self.env.limits.linear
            n = np.linalg.norm(v)
            if n > vmax:
                v *= vmax / n
            yield self._action(v, self.kp_ang * dr)

    def set_gripper(self, value: float, steps: int | None = None) -> Iterator[np.ndarray]:
        self.gripper = value
        for _ in range(self.grasp_steps if steps is None else steps):
            yield self._action(np.zeros(3), np.zeros(3))

    def pick(self, body: str, grasp_z: float, rot=DOWN, approach: float = 0.12, lift_to: float = 0.22) -> Iterator[np.ndarray]:
        """Hover over `body`, go down to `grasp_z` (tcp height), close, lift straight up to `lift_to`."""
        xy = self.env.body_pos(body)[:2]
        yield from self.move_to([*xy, grasp_z + approach], rot)
        xy = self.env.body_pos(body)[:2]
        yield from self.move_to([*xy, grasp_z], rot, tol=0.006, speed=0.6)
        yield from self.set_gripper(CLOSE)
        p = self.env.tcp_pose()[0]
        yield from self.move_to([p[0], p[1], lift_to], rot, speed=0.8)

    def place(self, xyz, rot=DOWN, carry_z: float = 0.22) -> Iterator[np.ndarray]:
        """Carry to above `xyz` at `carry_z`, go down to `xyz`, open, and back up."""
        xyz = np.asarray(xyz, dtype=float)
        yield from self.move_to([xyz[0], xyz[1], max(carry_z, xyz[2])], rot, tol=0.015)
        yield from self.move_to(xyz, rot, tol=0.01, speed=0.6)
        yield from self.set_gripper(OPEN)
        yield from self.move_to([xyz[0], xyz[1], xyz[2] + 0.1], rot, tol=0.02)


class PineappleBowlExpert(TabletopExpert):
    def script(self):
        yield from self.pick("pineapple", grasp_z=0.045)
        bowl = self.env.body_pos("bowl")
        yield from self.place([bowl[0], bowl[1], 0.12])


def _experts():
    from sg_bench.envs.tabletop.pineapple_bowl import PineappleBowlEnv

    return {PineappleBowlEnv: PineappleBowlExpert}


TABLETOP_EXPERTS = _experts()
