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
    max_accel = 0.6  # m/s^2 of commanded tcp velocity change (a person's hand does not jerk a held toy)
    max_ang_accel = 4.0  # rad/s^2

    def __init__(self, env: TabletopEnv):
        self.env = env
        self._script: Iterator[np.ndarray] | None = None
        self.gripper = OPEN
        self._last = np.zeros(6)

    def reset(self) -> None:
        self.gripper = OPEN
        self._last = np.zeros(6)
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
        """Normalised action for tcp velocity `v` and angular velocity `w`, rate-limited and clipped."""
        lim, dt = self.env.limits, 1.0 / self.env.control_hz
        v = np.clip(v, -lim.linear, lim.linear)
        w = np.clip(w, -lim.angular, lim.angular)
        v = self._last[:3] + np.clip(v - self._last[:3], -self.max_accel * dt, self.max_accel * dt)
        w = self._last[3:] + np.clip(w - self._last[3:], -self.max_ang_accel * dt, self.max_ang_accel * dt)
        self._last = np.concatenate([v, w])
        return np.concatenate([v / lim.linear, w / lim.angular, [self.gripper]]).astype(np.float32)

    def move_to(self, pos, rot=DOWN, tol: float = 0.008, ang_tol: float = 0.05, max_steps: int = 90,
                speed: float = 1.0) -> Iterator[np.ndarray]:
        """Servo the tcp to `pos`/`rot`; `speed` scales the velocity limit (1 = the action limit).

        Returns (as the generator's value) whether the pose was reached within `max_steps`."""
        pos = np.asarray(pos, dtype=float)
        for _ in range(max_steps):
            p, r = self.env.tcp_pose()
            dp, dr = pos - p, rotation_error(rot, r)
            if np.linalg.norm(dp) < tol and np.linalg.norm(dr) < ang_tol:
                return True
            v = self.kp_lin * dp
            vmax = speed * self.env.limits.linear
            n = np.linalg.norm(v)
            if n > vmax:
                v *= vmax / n
            yield self._action(v, self.kp_ang * dr)
        return False

    def move_joints_to(self, pos, rot, max_steps: int = 120, tol: float = 0.05) -> Iterator[np.ndarray]:
        """Reach a pose far from the current one (e.g. a wrist flip) along a joint-space path.

        The joint target comes from IK; each step commands the tcp twist ``J(q) k (q* - q)``, so the arm moves
        roughly straight in joint space instead of getting stuck at a joint limit, then `move_to` refines.
        """
        env, ctrl = self.env, self.env.controller
        q_goal = env.solve_ik(np.asarray(pos, float), rot, q0=env.data.qpos[ctrl.qpos_idx].copy(), iters=400)
        jacp, jacr = np.zeros((3, env.model.nv)), np.zeros((3, env.model.nv))
        for _ in range(max_steps):
            dq = q_goal - env.data.qpos[ctrl.qpos_idx]
            if np.max(np.abs(dq)) < tol:
                break
            import mujoco

            mujoco.mj_jacSite(env.model, env.data, jacp, jacr, ctrl.tcp_site)
            twist = np.vstack([jacp[:, ctrl.dof_idx], jacr[:, ctrl.dof_idx]]) @ (2.0 * dq)
            yield self._action(twist[:3], twist[3:])
        yield from self.move_to(pos, rot, max_steps=40)

    def set_gripper(self, value: float, steps: int | None = None) -> Iterator[np.ndarray]:
        self.gripper = value
        for _ in range(self.grasp_steps if steps is None else steps):
            yield self._action(np.zeros(3), np.zeros(3))

    def pick(self, body: str, grasp_z: float, rot=None, approach: float = 0.12, lift_to: float = 0.22) -> Iterator[np.ndarray]:
        """Hover over `body`, go down to `grasp_z` (tcp height), close, lift straight up to `lift_to`."""
        rot = grasp_rotation(self.env, body) if rot is None else rot
        xy = self.env.body_pos(body)[:2]
        yield from self.move_to([*xy, grasp_z + approach], rot)
        xy = self.env.body_pos(body)[:2]
        yield from self.move_to([*xy, grasp_z], rot, tol=0.006, speed=0.6)
        yield from self.set_gripper(CLOSE)
        p = self.env.tcp_pose()[0]
        yield from self.move_to([p[0], p[1], lift_to], rot, speed=0.6, tol=0.015)

    def place(self, xyz, rot=DOWN, carry_z: float = 0.22) -> Iterator[np.ndarray]:
        """Carry to above `xyz` at `carry_z`, go down to `xyz`, open, and back up."""
        xyz = np.asarray(xyz, dtype=float)
        above = [xyz[0], xyz[1], max(carry_z, xyz[2])]
        if not (yield from self.move_to(above, rot, tol=0.015, max_steps=60)):
            yield from self.move_joints_to(above, rot)  # the straight path ran into a joint limit
        yield from self.move_to(xyz, rot, tol=0.01, speed=0.6)
        yield from self.set_gripper(OPEN)
        yield from self.move_to([xyz[0], xyz[1], xyz[2] + 0.1], rot, tol=0.02)


class PineappleBowlExpert(TabletopExpert):
    def script(self):
        yield from self.pick("pineapple", grasp_z=GRASP_Z["pineapple"])
        bowl = self.env.body_pos("bowl")
        yield from self.place([bowl[0], bowl[1], 0.12])


# Pointing +x with the wrist camera above the gripper (from DOWN: yaw 180 degrees, then pitch 90 about y).
FORWARD = rot_y(-np.pi / 2) @ DOWN @ rot_z(np.pi)
# Tcp heights for top-down grasps: the pads at the height of the toy's centre of mass
# (a grasp below it tips over slowly), the palm (3.5 cm above the tcp) clear of its top.
GRASP_Z = {"pineapple": 0.052, "apple": 0.034, "banana": 0.018}


def grasp_rotation(env: TabletopEnv, body: str) -> np.ndarray:
    """Top-down grasp turned to the toy's yaw: across an elongated toy (banana, mod pi), onto two flat faces of a
    box-shaped toy base (mod pi/2), by the smallest wrist turn."""
    quat = env.data.body(body).xquat
    yaw = 2.0 * np.arctan2(quat[3], quat[0])
    period = np.pi if body == "banana" else np.pi / 2
    yaw = (yaw + period / 2) % period - period / 2
    return rot_z(yaw) @ DOWN


class FeedAnimalsExpert(TabletopExpert):
    def script(self):
        env = self.env
        yield from self.set_gripper(OPEN, steps=3)  # a look at the animal from the start pose
        fruit = env.target_fruit
        yield from self.pick(fruit, grasp_z=GRASP_Z[fruit])
        a = env.body_pos(env.animal)[:2]
        q = env.model.body(env.animal).quat
        yaw = 2 * np.arctan2(q[3], q[0])
        side = np.array([-np.sin(yaw), np.cos(yaw)])  # beside the animal (not onto its head or tail)...
        side *= np.sign(side @ -a) or 1.0  # ...on the robot's side
        drop = a + 0.1 * side
        yield from self.place([drop[0], drop[1], GRASP_Z[fruit] + 0.015])


class FeedGiraffeExpert(TabletopExpert):
    scan_pitch = np.deg2rad(55.0)

    def script(self):
        env = self.env
        # Scan: pitch the camera up towards the shelf and look into each level, top to bottom, stopping as soon
        # as the giraffe is in view (as a person would).
        look = rot_y(-self.scan_pitch) @ DOWN
        for k in reversed(env.LEVELS):
            lip = env.lip_center(k)
            yield from self.move_joints_to([0.3, lip[1], lip[2] + 0.12], look, max_steps=60)
            if env._subtask_success[0]:
                yield from self.set_gripper(OPEN, steps=3)
                break
        yield from self.move_joints_to([0.36, 0.0, 0.3], DOWN)
        yield from self.pick("pineapple", grasp_z=GRASP_Z["pineapple"], lift_to=0.25)
        lip = env.lip_center(env.level)
        yield from self.place([lip[0], lip[1], lip[2] + GRASP_Z["pineapple"] + 0.015], carry_z=lip[2] + 0.15)


class CleanTableExpert(TabletopExpert):
    def script(self):
        from sg_bench.envs.tabletop.clean_table import CABINET_DEPTH, CABINET_X

        env = self.env
        slots = [-0.09, 0.0, 0.09]
        remaining = list(env.active_toys)
        k = 0
        while remaining:
            tcp = env.tcp_pose()[0]
            toy = min(remaining, key=lambda t: np.linalg.norm(env.body_pos(t)[:2] - tcp[:2]))
            remaining.remove(toy)
            yield from self.pick(toy, grasp_z=GRASP_Z[toy], lift_to=0.3)
            drawer = env.body_pos("cabinet_drawer")
            inner_depth = CABINET_DEPTH - 0.022
            x = drawer[0] - inner_depth / 2 + 0.075
            yield from self.place([x, drawer[1] + slots[k], 0.2], carry_z=0.3)  # toys clear the cabinet top
            k += 1
        # Push the drawer shut with the closed gripper, below the handle.
        drawer = env.body_pos("cabinet_drawer")
        front = drawer[0] - (CABINET_DEPTH - 0.022) / 2 - 0.012
        closed_front = CABINET_X - 0.005 - (CABINET_DEPTH - 0.022) / 2 - 0.012
        self.gripper = CLOSE
        yield from self.move_to([front - 0.06, drawer[1], 0.22], tol=0.015)
        yield from self.move_to([front - 0.06, drawer[1], 0.04], tol=0.01)
        yield from self.move_to([closed_front + 0.01, drawer[1], 0.04], tol=0.01, speed=0.5, max_steps=60)
        yield from self.move_to([closed_front - 0.08, drawer[1], 0.1], tol=0.02)


def _experts():
    from sg_bench.envs.tabletop.clean_table import CleanTableEnv
    from sg_bench.envs.tabletop.feed_animals import FeedAnimalsEnv
    from sg_bench.envs.tabletop.feed_giraffe import FeedGiraffeEnv
    from sg_bench.envs.tabletop.pineapple_bowl import PineappleBowlEnv

    return {
        PineappleBowlEnv: PineappleBowlExpert,
        FeedAnimalsEnv: FeedAnimalsExpert,
        FeedGiraffeEnv: FeedGiraffeExpert,
        CleanTableEnv: CleanTableExpert,
    }


TABLETOP_EXPERTS = _experts()
