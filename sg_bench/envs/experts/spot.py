"""Scripted experts for the Spot tasks: base navigation in locomotion mode, arm IK in manipulation mode.

Object facts (poses, the door's angle) come from the expert's `Belief` (``self.belief``), re-read every step
while walking (closed loop); arm targets are read when each arm move starts (the base stands still then). The
robot's own state (base odometry, arm joints, the grasp) is proprioception, read from the simulator.

Experts record the raw mode they command (1 manipulation, 0 locomotion); `smoothed_mode` turns the record into
the supplement's training target. Arm motions are joint-space interpolations towards IK solutions, at most
`arm_speed` rad/s per joint.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from sg_bench.envs.experts.belief import Belief
from sg_bench.envs.robots.spot import ARM_JOINTS as ARM_JOINT_NAMES
from sg_bench.envs.robots.spot import ARM_STOW, JAW_FACE, MAX_SPEED, clip_norm
from sg_bench.envs.spot.heat_up_tea import DOOR_OPEN_TO
from sg_bench.envs.tabletop.base import rotation_error

ARM_READY = np.array([0.0, -1.0, 1.8, 0.0, 0.8, 0.0])  # unfolded in front of the body: a good IK seed

STOP_REACH = 0.06  # m: with stop="varied", a grasp's stop lies up to this much nearer or further than the standoff
STOP_YAW = 0.12  # rad: ...and its heading up to this much off the object (about 10 cm across, at the reach)

DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # gripper x axis pointing down


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


class SpotExpert:
    revision = 1  # bumped when a script's behaviour changes (see `sg_bench.envs.experts.expert_revision`)
    arm_speed = 1.5  # rad/s
    kp_base, kp_yaw = 1.5, 2.0

    look_speed = 1.0  # normalised yaw rate of a look-around (1 rad/s)

    OPTIONS = {"stop": ("exact", "varied", "varied_all")}
    """``stop``: where the base stops to grasp: at the task's standoff from the object, facing it (the default), or
    off that by a draw per approach, up to `STOP_REACH` nearer or further and `STOP_YAW` in heading, so that the
    demos' arm reaches cover the stops a learned base makes (the IK reaches the object from wherever it stopped).
    ``"varied"`` varies the stops before the objects' grasps (the box, the cup); ``"varied_all"`` the stop before
    the microwave door's handle too (the same as ``"varied"`` where a task has no door)."""

    def __init__(self, env, knowledge: str = "privileged", stop: str = "exact"):
        self.env = env
        self.stop = stop
        self.belief = Belief(env, knowledge)
        self._script: Iterator[np.ndarray] | None = None
        self.modes: list[int] = []
        # A legged base stands still below ~0.15 m/s, so the learned backend gets a floor on the commanded speed
        # while a goal is still out of tolerance (normalised units: 0.25 m/s, 0.3 rad/s); holonomic needs none.
        learned = getattr(env, "base_name", "holonomic") == "learned"
        self.min_lin, self.min_ang = (0.25 / MAX_SPEED, 0.3) if learned else (0.0, 0.0)

    def _floored(self, v, w, far: bool, turned: bool):
        v, w = np.asarray(v, float), float(w)
        norm = np.linalg.norm(v)
        if far and 0 < norm < self.min_lin:
            v = v * self.min_lin / norm
        if turned and 0 < abs(w) < self.min_ang:
            w = np.sign(w) * self.min_ang
        return (v[0], v[1], w)

    def reset(self, seed: int | None = None) -> None:
        self.belief.reset()
        self.gave_up: str | None = None
        self.modes = []
        self.arm_target = ARM_STOW.copy()
        self.gripper = 1.0
        # drawn from the env's generator only when used, so that the default's demos are the same as before
        self._stop_rng = np.random.default_rng(int(self.env.np_random.integers(2**31))) if self.stop != "exact" \
            else None
        self._script = self.script()

    def stop_offset(self, fixture: bool = False) -> tuple[float, float]:
        """(nearer or further, heading) of the next grasp's stop from the standoff: (0, 0) with ``stop="exact"``,
        and before a fixture's handle (`fixture`) unless ``stop="varied_all"``."""
        if self._stop_rng is None or (fixture and self.stop != "varied_all"):
            return 0.0, 0.0
        return (float(self._stop_rng.uniform(-STOP_REACH, STOP_REACH)),
                float(self._stop_rng.uniform(-STOP_YAW, STOP_YAW)))

    def act(self, obs=None, info=None) -> np.ndarray:
        if self._script is None:
            self.reset()
        self.belief.update()
        try:
            a = next(self._script)
        except StopIteration:
            a = self._action(mode=1)
        except LookupError as exc:  # an object it needs never came into view: it gives up and holds still
            self.gave_up = str(exc)
            self._script = iter(())
            a = self._action(mode=1)
        self.modes.append(int(a[10] > 0.5))
        return a

    def _action(self, base=(0.0, 0.0, 0.0), mode: int = 0) -> np.ndarray:
        return np.concatenate([base, self.arm_target, [self.gripper, float(mode)]]).astype(np.float32)

    # ------------------------------------------------------------ base
    def walk_to(self, xy, yaw: float | None = None, tol: float = 0.04, yaw_tol: float = 0.05, max_steps: int = 200):
        """Turn towards the goal, walk, and turn to `yaw` (locomotion mode).

        `xy` may be a callable returning ``(xy, yaw)``, re-read every step (a goal computed from the belief)."""
        env = self.env
        goal = xy if callable(xy) else (lambda: (xy, yaw))
        for _ in range(max_steps):
            xy, yaw = goal()
            x, y, th = env.base.pose(env.data)
            d = np.asarray(xy) - [x, y]
            dist = np.linalg.norm(d)
            if dist < tol and abs(wrap(yaw - th)) < yaw_tol:
                return
            heading = np.arctan2(d[1], d[0]) if dist > 0.15 else yaw
            c, s = np.cos(th), np.sin(th)
            local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
            v = clip_norm(self.kp_base * local / MAX_SPEED, 1.0) if abs(wrap(heading - th)) < 0.6 else np.zeros(2)
            w = np.clip(self.kp_yaw * wrap(heading - th), -1, 1)
            yield self._action(base=self._floored(v, w, dist >= tol, abs(wrap(yaw - th)) >= yaw_tol), mode=0)

    def shift_to(self, xy, yaw: float, tol: float = 0.02, yaw_tol: float = 0.03, max_steps: int = 100,
                 speed: float = 1.0):
        """Step to `xy` keeping the heading at `yaw` (sideways or backwards, no turning towards the goal)."""
        env = self.env
        for _ in range(max_steps):
            x, y, th = env.base.pose(env.data)
            d = np.asarray(xy) - [x, y]
            if np.linalg.norm(d) < tol and abs(wrap(yaw - th)) < yaw_tol:
                return
            c, s = np.cos(th), np.sin(th)
            local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
            v = clip_norm(self.kp_base * local / MAX_SPEED, speed)
            w = np.clip(self.kp_yaw * wrap(yaw - th), -1, 1)
            yield self._action(base=self._floored(v, w, np.linalg.norm(d) >= tol, abs(wrap(yaw - th)) >= yaw_tol),
                               mode=0)

    def look_for(self, name: str, max_turn: float = 2 * np.pi, direction: int = 1):
        """Turn on the spot (`direction` +1: left, -1: right) until `name` is in view of an observation camera (a
        teleoperator's look-around).

        Returns the yaw turned through (positive: left)."""
        env = self.env
        turned, last = 0.0, env.base.pose(env.data)[2]
        while not self.belief.visible[name] and abs(turned) < max_turn:
            yield self._action(base=(0.0, 0.0, direction * self.look_speed), mode=0)
            th = env.base.pose(env.data)[2]
            turned += wrap(th - last)
            last = th
        return turned

    def face(self, name: str, max_steps: int = 100):
        """Turn on the spot to face `name`'s believed position."""
        env = self.env
        here = env.base.pose(env.data)[:2].copy()

        def goal():
            d = self.belief.pos(name)[:2] - here
            return here, float(np.arctan2(d[1], d[0]))
        yield from self.walk_to(goal, max_steps=max_steps)

    # ------------------------------------------------------------- arm
    def arm_ik(self, pos, rot=DOWN, iters: int = 200) -> np.ndarray:
        """Arm joints putting the grip site at `pos` with orientation `rot` (world frame, current base pose).

        Damped least squares from two seeds (the current arm and an unfolded ready pose); the ready pose's
        solution wins only when it is clearly better (1 mm), since it may lie on another branch and swing the arm
        round (which, holding a hinged door, flings the door).
        """
        best, best_err = self._ik_from(np.asarray(pos, float), rot, self.env.data.qpos[self.env.arm_qpos].copy(),
                                       iters)
        q, err = self._ik_from(np.asarray(pos, float), rot, ARM_READY, iters)
        return q if err < best_err - 1e-3 else best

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

    def move_line(self, start, end, rot, pieces: int = 6, tol: float = 0.03):
        """Move the grip site along a straight line (IK at `pieces` points), e.g. into an opening."""
        for t in np.linspace(0.0, 1.0, pieces + 1)[1:]:
            yield from self.move_arm(self.arm_ik((1 - t) * np.asarray(start) + t * np.asarray(end), rot), tol=tol,
                                     max_steps=15, settle=0)
        yield from self.move_arm(self.arm_ik(end, rot), tol=tol, max_steps=15, settle=2)

    def set_gripper(self, value: float, steps: int = 5):
        """Ramp the gripper command to `value` over `steps` (a slammed finger launches what it hits)."""
        start = self.gripper
        for k in range(1, steps + 1):
            self.gripper = start + (value - start) * k / steps
            yield self._action(mode=1)

    def close_on(self, name: str, steps: int = 10, wait: int = 10):
        """Ramp the gripper closed, then hold still until `name` is grasped (the capped finger lags the ramp)."""
        yield from self.set_gripper(1.0, steps=steps)
        for _ in range(wait):
            if self.env.grasp is None or self.env.grasp.held == name:
                return
            yield self._action(mode=1)

    def world_point(self, local_xy, z) -> np.ndarray:
        x, y, th = self.env.base.pose(self.env.data)
        c, s = np.cos(th), np.sin(th)
        return np.array([x + c * local_xy[0] - s * local_xy[1], y + s * local_xy[0] + c * local_xy[1], z])


JAW_GAP = 0.012  # fixed jaw this far beside the box face before closing (flush, it lands on the box)
JAW_TOL = 0.005  # rad per arm joint before closing


class ThrowTrashExpert(SpotExpert):
    """Look round for the trash can, pick up the box, walk to the can and drop the box in.

    Reads from the belief: the trash can's position (seen in the look-around, then behind the robot while the
    box is picked; the walk to it re-reads it every step), the box's position and yaw (in view at the start and
    while it is picked). The look-around turns left until the can is in view, then back the shorter way to face
    the box: no target is set from an object that no camera has shown.
    """

    reach = 0.8  # how far in front of the body centre the gripper works

    def approach_box(self):
        env = self.env
        here = env.base.pose(env.data)[:2].copy()
        box = self.belief.pos("box")[:2]
        yaw = float(np.arctan2(box[1] - here[1], box[0] - here[0]))
        u = np.array([np.cos(yaw), np.sin(yaw)])
        along, turn = self.stop_offset()
        yield from self.walk_to(lambda: (self.belief.pos("box")[:2] - (self.reach + along) * u, yaw + turn))

    def look_around(self):
        yield from self.look_for("trash_can")  # then `approach_box` turns back to the box the shorter way

    def script(self):
        env = self.env
        from sg_bench.envs.spot.throw_trash import BOX_HALF, CAN_HEIGHT

        yield from self.look_around()
        for _attempt in range(3):  # a missed grasp is retried from a fresh approach, as a teleoperator would
            yield from self.approach_box()
            box = self.belief.pos("box").copy()
            _, _, th = env.base.pose(env.data)
            box_yaw = th + (wrap(self.belief.yaw("box") - th) + np.pi / 4) % (np.pi / 2) - np.pi / 4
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

        def to_can():
            can, here = self.belief.pos("trash_can")[:2], env.base.pose(env.data)[:2]
            d = can - here
            yaw = float(np.arctan2(d[1], d[0]))
            return can - 0.75 * np.array([np.cos(yaw), np.sin(yaw)]), yaw
        yield from self.walk_to(to_can)
        top = np.array([*self.belief.pos("trash_can")[:2], CAN_HEIGHT + 0.2])
        yield from self.move_arm(self.arm_ik(top))
        yield from self.set_gripper(-1.0, steps=8)
        yield from self.move_arm(ARM_STOW, max_steps=30)


SIDE_GAP = 0.01  # side grasps: the fixed jaw's face this far from the object before the finger closes
SIDE_DEPTH = 0.015  # and the object's centre this far beyond the grip site along the jaw: the open finger's root
                    # reaches 18 cm along the wrist and pushes out what it touches while closing


def side_grasp_site(centre, radius: float, rot: np.ndarray) -> np.ndarray:
    """Where the grip site goes for the jaws to close on a round object of `radius` at `centre` (wrist `rot`)."""
    return np.asarray(centre) - (radius + SIDE_GAP - JAW_FACE) * rot[:, 2] - SIDE_DEPTH * rot[:, 0]


# Gripper pointing along +x with the jaws closing sideways (the wrist's z axis along +y): a side grasp.
FORWARD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class HeatUpTeaExpert(SpotExpert):
    """Open the door part way (`DOOR_OPEN_TO`: 35-55 degrees, random per demo), fetch the cup, push the door wide open
    with the body, place the cup inside.

    Positions are planned in the microwave's frame (its opening faces local -x; the robot works facing +x).
    Reads from the belief: the door's pose and angle, which also give the microwave's frame (every door and
    placing target is planned in it: where to grasp and pull the handle, the push line along the counter, where
    the free edge is, when the push is done, where the cup goes in), or the oven's own pose while only the oven
    is in view; the cup's position and yaw (walk and grasp; re-read every step of the walk). It first looks round
    (towards the cup's side of the room) until the cup is in view, then turns back to the microwave; the cup is
    held while it is placed (felt, so its offset in the gripper is known at every level). In the ``side`` layout
    it comes back from the cup sideways along the counter, facing it, to just right of the door's free edge.
    """

    revision = 3  # 2: the side layout's blind return along the counter, the door pushed wide; 3: the oven placed
                  # within +-0.7 m across (was +-0.4), so where it is must be remembered
    reach = 0.8  # cup centre ahead of the base when picking
    jaw_gap = 0.005  # the fixed jaw's face this close to the cup: the finger's first touch completes the grasp
    grasp_height = 0.042  # grip site above the cup's bottom: the cup wholly between the jaws, tips 6 mm off the table
    push_to = np.deg2rad(100)  # the body pushes the door at least this far open
    push_y = 0.18  # ...which it is once the body's centre is this far left of the oven's centre (measured)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        rng = np.random.default_rng(int(self.env.np_random.integers(2**31)))
        self.open_to = np.deg2rad(rng.uniform(*DOOR_OPEN_TO))  # how far the arm opens the door: varies per demo

    def _mw(self) -> tuple[np.ndarray, np.ndarray]:
        """The believed microwave pose (position, 3x3 rotation), from the door's: the door is what the cameras see
        of the oven from the front (the oven's own walls' centres hide behind the door and the counter's edge).
        When the oven itself is in view and the door is not (its side wall, from beside the counter), from the
        oven's."""
        r = np.zeros(9)
        if self.belief.visible["microwave"] and not self.belief.visible["microwave_door"]:
            mujoco.mju_quat2Mat(r, self.belief.quat("microwave"))
            return self.belief.pos("microwave"), r.reshape(3, 3)
        mujoco.mju_quat2Mat(r, self.belief.quat("microwave_door"))
        r = r.reshape(3, 3) @ rot_z(self.door_angle())  # the door turns about the hinge's -z axis
        return self.belief.pos("microwave_door") - r @ self.env.hinge(), r

    def from_microwave(self, p) -> np.ndarray:
        pos, r = self._mw()
        return pos + r @ np.asarray(p, float)

    def to_microwave(self, p) -> np.ndarray:
        pos, r = self._mw()
        return r.T @ (np.asarray(p, float) - pos)

    def door_angle(self) -> float:
        return float(self.belief.extra("microwave_door", "angle"))

    def mw_pose(self, local_xy):
        """World xy of a point given in the microwave's frame."""
        return self.from_microwave([*local_xy, 0.0])[:2]

    def mw_yaw(self, local_yaw: float = 0.0) -> float:
        r = self._mw()[1]
        return float(np.arctan2(r[1, 0], r[0, 0])) + local_yaw

    def look_around(self):
        """Turn towards the cup's side of the room (right in the ``side`` layout, left in ``behind``) until the cup is
        in view, then back to face the microwave (the shorter way)."""
        yield from self.look_for("cup", direction=-1 if self.env.layout == "side" else 1)
        yield from self.face("microwave_door")

    def mw_rot(self, local_yaw: float = 0.0, base: np.ndarray = FORWARD) -> np.ndarray:
        return rot_z(self.mw_yaw(local_yaw)) @ base

    def open_door(self):
        from sg_bench.envs.spot.heat_up_tea import MW_DEPTH

        env = self.env
        front = -MW_DEPTH / 2 - 0.02
        along, turn = self.stop_offset(fixture=True)
        yield from self.walk_to(lambda: (self.mw_pose([front - 1.0 - along, -0.1]), self.mw_yaw() + turn))
        for _attempt in range(3):
            rot = self.mw_rot()
            jaw = side_grasp_site(self.from_microwave(env.handle(0.0)), 0.011, rot)
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw - 0.1 * rot[:, 0], rot))
            yield from self.move_arm(self.arm_ik(jaw, rot), tol=JAW_TOL, settle=5)
            yield from self.close_on("microwave_door")
            if env.grasp is None or env.grasp.held == "microwave_door":
                break
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw - 0.15 * rot[:, 0], rot))
        # Pull the handle round the hinge in small steps, turning the gripper with the door: the targets carry the
        # gripper's actual pose in the door's frame round the hinge, so the arm follows the door's own arc and
        # the weld (and the base) feel no more than the hinge's friction.
        site = env.model.site("spot/grip").id
        r_door = np.zeros(9)
        mujoco.mju_quat2Mat(r_door, self.belief.quat("microwave_door"))
        hinge, r_door = self.belief.pos("microwave_door").copy(), r_door.reshape(3, 3)
        p_local = r_door.T @ (env.data.site_xpos[site] - hinge)
        r_local = r_door.T @ env.data.site_xmat[site].reshape(3, 3)
        start = self.door_angle()
        for angle in np.linspace(start, self.open_to, 10)[1:]:
            r_at = rot_z(-(angle - start)) @ r_door  # the door turns about the hinge's -z axis
            yield from self.move_arm(self.arm_ik(hinge + r_at @ p_local, r_at @ r_local), tol=0.05,
                                     max_steps=10, settle=0)
        yield from self.set_gripper(-1.0, steps=4)
        rot = self.mw_rot(-self.door_angle())
        yield from self.move_arm(self.arm_ik(env.data.site_xpos[site] - 0.12 * rot[:, 0], rot))
        yield from self.move_arm(ARM_STOW, max_steps=30)

    def pick_cup(self):
        """Walk up to the cup and grasp it from above across its (square) collider, like Throw-Trash's box."""
        from sg_bench.envs.assets.objects import CUP_COLLIDER
        from sg_bench.envs.spot.heat_up_tea import CUP_RADIUS

        env = self.env
        half = CUP_COLLIDER * CUP_RADIUS
        along, turn = self.stop_offset()

        def to_cup():
            cup, here = self.belief.pos("cup")[:2], env.base.pose(env.data)[:2]
            yaw = float(np.arctan2(cup[1] - here[1], cup[0] - here[0]))
            return cup - (self.reach + along) * np.array([np.cos(yaw), np.sin(yaw)]), yaw + turn

        for attempt in range(3):
            yield from self.walk_to(to_cup, max_steps=600)
            cup = self.belief.pos("cup").copy()
            _, _, th = env.base.pose(env.data)
            cup_yaw = th + (wrap(self.belief.yaw("cup") - th) + np.pi / 4) % (np.pi / 2) - np.pi / 4
            rot = rot_z(cup_yaw) @ DOWN  # the jaws close across the collider face nearest the heading
            gap = self.jaw_gap - 0.004 * attempt  # a retry puts the fixed jaw closer (a stalled finger)
            jaw = cup + [0, 0, self.grasp_height] - (half + gap - JAW_FACE) * rot[:, 2]
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw + [0, 0, 0.12], rot))
            yield from self.move_arm(self.arm_ik(jaw, rot), tol=JAW_TOL, settle=5)
            yield from self.close_on("cup")
            if env.grasp is None or env.grasp.held == "cup":
                break
            yield from self.set_gripper(-1.0, steps=4)
            yield from self.move_arm(self.arm_ik(jaw + [0, 0, 0.2], rot))
        yield from self.move_arm(self.arm_ik(jaw + [0, 0, 0.1], rot))
        yield from self.move_arm(self.arm_ik(self.world_point([0.35, 0.0], 1.0), rot))

    def nudge_door(self):
        """Walk in beside the door's free edge and push the door's inner face sideways with the body."""
        from sg_bench.envs.spot.heat_up_tea import DOOR_THICKNESS, MW_DEPTH, MW_WIDTH

        env = self.env
        front = -MW_DEPTH / 2 - DOOR_THICKNESS

        def side() -> float:
            a = self.door_angle()  # the angle the door was left at, as the belief holds it
            edge = env.hinge()[:2] + MW_WIDTH * np.array([-np.sin(a), -np.cos(a)])
            return float(edge[1] - 0.2)  # the body's left flank clears the free edge on the way in
        if env.layout == "side":
            # From the cup table: turn to face the counter where it stands, step onto the push line and walk
            # sideways along the counter to just right of the door's free edge. The microwave and its door stay
            # beside the body, out of both cameras' view, until the oven's side wall comes in over the last metre
            # and the door once the body pushes it: where they are, and how far the door was opened, come from
            # memory of the first subtask.
            here = env.base.pose(env.data)[:2].copy()
            yield from self.shift_to(here, self.mw_yaw(), max_steps=60)
            y_here = float(self.to_microwave([*env.base.pose(env.data)[:2], 0.0])[1])
            yield from self.shift_to(self.mw_pose([front - 0.5, y_here]), self.mw_yaw())
            yield from self.shift_to(self.mw_pose([front - 0.5, side()]), self.mw_yaw(), max_steps=150, speed=0.6)
        else:
            yield from self.walk_to(lambda: (self.mw_pose([front - 1.1, side()]), self.mw_yaw()), max_steps=600)
        yaw = self.mw_yaw()
        yield from self.shift_to(self.mw_pose([front - 0.5, side()]), yaw)
        for _ in range(120):
            if self.door_angle() >= self.push_to:
                break
            x, y, th = env.base.pose(env.data)
            local = self.to_microwave([x, y, 0.0])
            if local[1] >= self.push_y:  # the door is past `push_to` with the body there (out of view, close up)
                break
            # Strafe left, holding the heading; the body may give way backwards but never presses forwards: a
            # forward push on the free edge turns the door shut against the flank's push and the legs stall.
            vy = 0.35
            yield self._action(base=(np.clip(1.5 * (front - 0.5 - local[0]), -0.3, 0.05) / MAX_SPEED, vy / MAX_SPEED,
                                     np.clip(2.0 * wrap(yaw - th), -1, 1)), mode=0)
        yield from self.shift_to(self.mw_pose([front - 0.8, 0.0]), yaw)  # back off, centred on the opening

    def place_cup(self):
        from sg_bench.envs.spot.heat_up_tea import MW_DEPTH, MW_WALL

        env = self.env
        rot = self.mw_rot(np.pi / 2, base=DOWN)  # the finger opens sideways, clear of the oven's ceiling and back
        site = env.model.site("spot/grip").id
        # Where the cup sits in the gripper (the weld keeps it): place the gripper so the cup lands on target.
        r_now = env.data.site_xmat[site].reshape(3, 3)
        offset = r_now.T @ (self.belief.pos("cup") - env.data.site_xpos[site])
        z = MW_WALL + 0.015  # the cup's bottom, 1.5 cm above the floor when released
        outside = self.from_microwave([-MW_DEPTH / 2 - 0.12, 0.0, z]) - rot @ offset
        inside = self.from_microwave([0.0, 0.0, z]) - rot @ offset
        yield from self.move_arm(self.arm_ik(outside, rot))  # in front of the opening, then straight in
        yield from self.move_line(outside, inside, rot)
        yield from self.set_gripper(-1.0, steps=8)
        yield from self.move_line(inside, outside, rot, pieces=4)
        yield from self.move_arm(ARM_STOW, max_steps=30)

    def script(self):
        yield from self.look_around()
        yield from self.open_door()
        yield from self.pick_cup()
        yield from self.nudge_door()
        yield from self.place_cup()


def _experts():
    from sg_bench.envs.spot.heat_up_tea import HeatUpTeaEnv
    from sg_bench.envs.spot.throw_trash import ThrowTrashEnv

    return {ThrowTrashEnv: ThrowTrashExpert, HeatUpTeaEnv: HeatUpTeaExpert}


SPOT_EXPERTS = _experts()
