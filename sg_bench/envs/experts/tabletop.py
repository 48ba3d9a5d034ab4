"""Scripted experts for the tabletop tasks: a tcp pose servo driven by a per-task generator script.

Each script moves the wrist camera the way a person teleoperating would: it starts with an overview of the
table, goes down to the object it grasps (so the rest of the scene leaves the view), carries it at a low
height and only sees the goal again on arrival. Object facts (poses, which animal, which level) come from the
expert's `Belief` (``self.belief``) and are re-read on every step of a motion (closed loop): an object coming
back into view corrects the target; the robot's own state (tcp, joints, grasp) is read from the simulator.
Motion commands are P-control on the tcp pose, clipped to the
action limits, so a demo is a smooth velocity trajectory a policy can imitate.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from sg_bench.envs.experts.belief import Belief
from sg_bench.envs.tabletop.base import DOWN, TabletopEnv, rotation_error
from sg_bench.envs.tabletop.clean_table import CABINET_DEPTH, CABINET_X, PARKING, TOYS
from sg_bench.envs.tabletop.feed_animals import DIET, HIDDEN

OPEN, CLOSE = -1.0, 1.0


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class TabletopExpert:
    """Base of the tabletop experts. Subclasses write `script()` as a generator of actions."""
    revision = 1  # bumped when a script's behaviour changes (see `sg_bench.envs.experts.expert_revision`)

    kp_lin = 5.0  # 1/s
    kp_ang = 4.0  # 1/s
    grasp_steps = 8
    max_accel = 0.6  # m/s^2 of commanded tcp velocity change (a person's hand does not jerk a held toy)
    max_ang_accel = 4.0  # rad/s^2

    look_steps = 30  # how long `look_for` waits at the start view for an object to come into view

    def __init__(self, env: TabletopEnv, knowledge: str = "privileged"):
        self.env = env
        self.belief = Belief(env, knowledge)
        self._script: Iterator[np.ndarray] | None = None
        self.gripper = OPEN
        self._last = np.zeros(6)

    def reset(self, seed: int | None = None) -> None:
        self.belief.reset()
        self.gripper = OPEN
        self._last = np.zeros(6)
        self._start = self.env.tcp_pose()[0].copy()
        self.gave_up: str | None = None
        self._script = self.script()

    def act(self, obs=None, info=None) -> np.ndarray:
        if self._script is None:
            self.reset()
        self.belief.update()
        try:
            return next(self._script)
        except StopIteration:
            return self._action(np.zeros(3), np.zeros(3))
        except LookupError as exc:  # an object it needs never came into view: it gives up and holds still
            self.gave_up = str(exc)
            self._script = iter(())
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

        `pos` may be a callable returning the target, re-read every step (a target from the belief).
        Returns (as the generator's value) whether the pose was reached within `max_steps`."""
        target = pos if callable(pos) else (lambda: pos)
        for _ in range(max_steps):
            p, r = self.env.tcp_pose()
            dp, dr = np.asarray(target(), dtype=float) - p, rotation_error(rot, r)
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
            mujoco.mj_jacSite(env.model, env.data, jacp, jacr, ctrl.tcp_site)
            twist = np.vstack([jacp[:, ctrl.dof_idx], jacr[:, ctrl.dof_idx]]) @ (2.0 * dq)
            yield self._action(twist[:3], twist[3:])
        yield from self.move_to(pos, rot, max_steps=40)

    def set_gripper(self, value: float, steps: int | None = None) -> Iterator[np.ndarray]:
        self.gripper = value
        for _ in range(self.grasp_steps if steps is None else steps):
            yield self._action(np.zeros(3), np.zeros(3))

    def look_for(self, name: str) -> Iterator[np.ndarray]:
        """Go back to the start view (which shows the table) and wait there until `name` is known."""
        if self.belief.known(name):
            return
        yield from self.move_to(self._start, tol=0.02)
        for _ in range(self.look_steps):
            if self.belief.known(name):
                return
            yield self._action(np.zeros(3), np.zeros(3))

    def pick(self, body: str, grasp_z: float, rot=None, approach: float = 0.12,
             lift_to: float = 0.22) -> Iterator[np.ndarray]:
        """Hover over `body`, go down to `grasp_z` (tcp height), close, lift straight up to `lift_to`."""
        yield from self.look_for(body)
        rot = grasp_rotation(self.belief.quat(body), body) if rot is None else rot
        yield from self.move_to(lambda: [*self.belief.pos(body)[:2], grasp_z + approach], rot)
        yield from self.move_to(lambda: [*self.belief.pos(body)[:2], grasp_z], rot, tol=0.006, speed=0.6)
        yield from self.set_gripper(CLOSE)
        p = self.env.tcp_pose()[0]
        yield from self.move_to([p[0], p[1], lift_to], rot, speed=0.6, tol=0.015)

    def place(self, xyz, rot=DOWN, carry_z: float = 0.22, clearance: float = 0.0) -> Iterator[np.ndarray]:
        """Carry to above `xyz` at `carry_z` (at least `clearance` above `xyz`), go down to `xyz`, open, and back up.

        `xyz` may be a callable (re-read every step, e.g. from the belief)."""
        target = xyz if callable(xyz) else (lambda: np.asarray(xyz, dtype=float))

        def above():
            x = target()
            return [x[0], x[1], max(carry_z, x[2] + clearance)]
        if not (yield from self.move_to(above, rot, tol=0.015, max_steps=60)):
            yield from self.move_joints_to(above(), rot)  # the straight path ran into a joint limit
        yield from self.move_to(target, rot, tol=0.01, speed=0.6)
        yield from self.set_gripper(OPEN)
        xyz = np.asarray(target(), dtype=float)
        yield from self.move_to([xyz[0], xyz[1], xyz[2] + 0.1], rot, tol=0.02)


class PineappleBowlExpert(TabletopExpert):
    def script(self):
        yield from self.pick("pineapple", grasp_z=GRASP_Z["pineapple"])
        yield from self.look_for("bowl")
        yield from self.place(lambda: [*self.belief.pos("bowl")[:2], 0.12])


# Pointing +x with the wrist camera above the gripper (from DOWN: yaw 180 degrees, then pitch 90 about y).
FORWARD = rot_y(-np.pi / 2) @ DOWN @ rot_z(np.pi)
# Tcp heights for top-down grasps: the pads at the height of the toy's centre of mass
# (a grasp below it tips over slowly), the palm (3.5 cm above the tcp) clear of its top.
GRASP_Z = {"pineapple": 0.052, "apple": 0.034, "banana": 0.018}


def grasp_rotation(quat, body: str) -> np.ndarray:
    """Top-down grasp turned to the yaw of toy `body` with orientation `quat` (w x y z): across an elongated toy
    (banana, mod pi), onto two flat faces of a box-shaped toy base (mod pi/2), by the smallest wrist turn."""
    yaw = 2.0 * np.arctan2(quat[3], quat[0])
    period = np.pi if body == "banana" else np.pi / 2
    yaw = (yaw + period / 2) % period - period / 2
    return rot_z(yaw) @ DOWN


class FeedAnimalsExpert(TabletopExpert):
    """Reads from the belief: which animal stands on the table (in view from the start pose), the fruit's pose
    (pick) and the animal's position and yaw (the drop point beside it, re-read every step of the carry)."""

    def choose_animal(self) -> str:
        """The animal the belief puts on the table, one in view first (never-seen animals are not candidates)."""
        b = self.belief
        on_table = [a for a in self.env.ANIMALS if b.noticed(a) and b.get(a).pos[2] > HIDDEN[2] / 2]
        on_table.sort(key=lambda a: not b.visible[a])
        if not on_table:
            raise RuntimeError("no animal has been in view from the start pose; the FeedAnimals start view must "
                               "show the animal (check the task's ANIMAL_XY against the wrist camera)")
        return on_table[0]

    def drop_point(self, animal: str, fruit: str) -> np.ndarray:
        a = self.belief.pos(animal)[:2]
        yaw = self.belief.yaw(animal)
        side = np.array([-np.sin(yaw), np.cos(yaw)])  # beside the animal (not onto its head or tail)...
        side *= np.sign(side @ -a) or 1.0  # ...on the robot's side
        return np.array([*(a + 0.1 * side), GRASP_Z[fruit] + 0.015])

    def script(self):
        yield from self.set_gripper(OPEN, steps=3)  # a look at the animal from the start pose
        animal = self.choose_animal()
        fruit = DIET[animal]
        yield from self.pick(fruit, grasp_z=GRASP_Z[fruit])
        yield from self.place(lambda: self.drop_point(animal, fruit))


class FeedGiraffeExpert(TabletopExpert):
    """Reads from the belief: the shelf's y (place target), the giraffe's height, which gives its level
    (scanning stops as soon as the giraffe is in view; the place target is re-read every step of the carry), the
    pineapple's pose (pick)."""

    scan_pitch = np.deg2rad(55.0)

    def script(self):
        env, b = self.env, self.belief
        # Scan: pitch the camera up towards the shelf and look into each level, top to bottom, stopping as soon
        # as the giraffe is in view (as a person would).
        # The scan aims at the middle of the shelf's y range: the shelf is out of view from the start pose.
        look = rot_y(-self.scan_pitch) @ DOWN
        for k in reversed(env.LEVELS):
            lip = env.lip_center(k, shelf_y=float(np.mean(env.SHELF_Y)))
            for action in self.move_joints_to([0.3, lip[1], lip[2] + 0.12], look, max_steps=60):
                if b.visible["giraffe"]:
                    break
                yield action
            if b.visible["giraffe"]:
                yield from self.set_gripper(OPEN, steps=3)
                break
        yield from self.move_joints_to([0.36, 0.0, 0.3], DOWN)
        yield from self.pick("pineapple", grasp_z=GRASP_Z["pineapple"], lift_to=0.25)
        yield from self.look_for("giraffe")

        def target():
            lip = env.lip_center(env.level_at(b.pos("giraffe")[2]), shelf_y=b.pos("bookshelf")[1])
            return np.array([lip[0], lip[1], lip[2] + GRASP_Z["pineapple"] + 0.015])
        # carried 15 cm above the level's lip
        yield from self.place(target, carry_z=0.0, clearance=0.15 - GRASP_Z["pineapple"] - 0.015)


class CleanTableExpert(TabletopExpert):
    """Reads from the belief: which toys lie on the table (known, not parked under it, not inside the drawer) and their
    poses (pick), the drawer's position (placing slots and the push that closes it). It stores the nearest toy on the
    table (``toy_order="listed"``: the first of `TOYS` there) until none is left, then closes the drawer; it chooses
    only among toys that have been in view (`Belief.noticed`), at every knowledge level but memoryless.

    It looks first, as a teleoperator would: the start view misses a toy lying near the table's edge on the side
    away from the cabinet in about 1 episode in 10 with three toys (21 of 200 seeds), and an expert that never
    saw that toy closed the drawer without it. So the script starts by moving the wrist camera over the middle
    of the toy area (`survey`, about 15 steps at the start height), which shows every toy."""

    revision = 2  # 2: the survey at the start; 1 went straight to the nearest toy it had seen
    slots = (-0.09, 0.0, 0.09)  # drawer y offsets for the stored toys
    survey_steps = 3  # held at the survey pose
    OPTIONS = {"toy_order": ("nearest", "listed")}
    """``toy_order``: which toy on the table it stores next: the nearest to the gripper (the default), or the first
    of `TOYS` (pineapple, apple, banana: one order of kinds in every episode)."""

    def __init__(self, env, knowledge: str = "privileged", toy_order: str = "nearest"):
        super().__init__(env, knowledge)
        self.toy_order = toy_order

    def survey(self) -> Iterator[np.ndarray]:
        """Move the wrist camera over the middle of the toy area (the side of the table away from the believed
        drawer), at the start height, and hold it there a moment."""
        env = self.env
        low, high = env.toy_area(float(self.belief.pos("cabinet_drawer")[1]))
        yield from self.move_to([self._start[0], 0.5 * (low[1] + high[1]), self._start[2]], tol=0.02)
        for _ in range(self.survey_steps):
            yield self._action(np.zeros(3), np.zeros(3))

    def on_table(self) -> list[str]:
        b = self.belief
        drawer = b.pos("cabinet_drawer")
        return [t for t in TOYS if b.noticed(t) and b.get(t).pos[2] > PARKING[2] / 2
                and not self.env.drawer_holds(b.get(t).pos, drawer)]

    def script(self):
        env, b = self.env, self.belief
        inner_depth = CABINET_DEPTH - 0.022
        yield from self.survey()
        k = 0
        while remaining := self.on_table():
            tcp = env.tcp_pose()[0]
            toy = remaining[0] if self.toy_order == "listed" else \
                min(remaining, key=lambda t: np.linalg.norm(b.pos(t)[:2] - tcp[:2]))
            yield from self.pick(toy, grasp_z=GRASP_Z[toy], lift_to=0.3)
            slot = self.slots[k % len(self.slots)]

            def target(slot=slot):  # bound now: `place` calls it while it runs
                drawer = b.pos("cabinet_drawer")
                return np.array([drawer[0] - inner_depth / 2 + 0.075, drawer[1] + slot, 0.2])
            yield from self.place(target, carry_z=0.3)  # toys clear the cabinet top
            k += 1
        # Push the drawer shut with the closed gripper, below the handle.
        drawer = b.pos("cabinet_drawer")
        front = drawer[0] - inner_depth / 2 - 0.012
        closed_front = CABINET_X - 0.005 - inner_depth / 2 - 0.012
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
