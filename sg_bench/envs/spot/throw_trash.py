"""Throw-Trash: walk to a box, pick it up, and throw it into the trash can."""

from __future__ import annotations

import mujoco
import numpy as np

from sg_bench.envs.assets.objects import _free_body, _geom
from sg_bench.envs.base import ObjectState
from sg_bench.envs.spot.base import SpotEnv, add_room

ROOM = 3.0  # half width of the square room (m)
BOX_HALF = 0.05
CAN_RADIUS, CAN_HEIGHT = 0.22, 0.35
BOX_X, BOX_Y = (1.0, 1.6), (-0.6, 0.6)  # box xy range (m), ahead of the robot's start
CAN_BEARING, CAN_DIST = (110.0, 250.0), (1.3, 2.0)  # trash can: bearing (degrees) and distance from the start


def add_trash_can(parent, name: str = "trash_can", radius: float = CAN_RADIUS, height: float = CAN_HEIGHT):
    body = parent.add_body(name=name)
    grey = [0.3, 0.35, 0.4, 1]
    _geom(body, f"{name}/bottom", mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, 0.01], pos=[0, 0, 0.01], rgba=grey)
    n = 16
    seg = np.pi * radius / n * 1.15
    for k in range(n):
        a = 2 * np.pi * k / n
        _geom(body, f"{name}/wall{k}", mujoco.mjtGeom.mjGEOM_BOX, [0.01, seg, height / 2],
              pos=[radius * np.cos(a), radius * np.sin(a), height / 2], quat=[np.cos(a / 2), 0, 0, np.sin(a / 2)],
              rgba=grey)
    return body


class ThrowTrashEnv(SpotEnv):
    """Walk to the box, pick it up, and throw it into the trash can.

    **Description.** A small box lies on the floor in front of Spot; the trash can stands behind or beside the
    robot, out of the front camera's view while the robot faces the box, so a policy must remember where the
    can was (or search for it) after the pick. The demos look first, as a teleoperator would: the robot turns
    left on the spot until the can is in view, then back to the box (the shorter way), so the can has been
    seen before the walk to it and is out of view while the box is picked (v0 changed in place:
    before, the expert walked to a can no camera had shown).

    **What needs memory (measured; `sg-bench memory-demand`, 50 seeds).** trash_can out of view 76% of
    the steps, at most 183 steps (18.3 s) at a stretch; observed expert 98%, memoryless 36% (pick 58%, in_can
    36%).

    **Randomizations.** Box xy at 1.0-1.6 m ahead, y within +-0.6 m, random yaw; trash can at 1.3-2.0 m from
    the start, at a bearing of 110-250 degrees (behind the robot), inside the 6 m x 6 m room.

    **Subtasks.** ``pick``: the box is held (grasp weld on, or both jaws touching it) with its centre 20 cm
    above the floor.
    ``in_can``: the box rests inside the can (centre within its radius, below the rim), released.

    **Success.** ``in_can`` after ``pick``. The episode terminates on success.

    **Version history.** ``v0`` (2026-12-14), changed in place before versions were bumped: 2026-12-18 (commit
    a6f7cf4) the arm's servo targets follow the action at most `ARM_MAX_SPEED` (3 rad/s) and a diverging
    simulation truncates the episode with ``info["sim_unstable"]``. Result rows record the commit they ran at.
    A change from now on registers ``-v1`` beside ``-v0``.
    """

    subtask_names = ("pick", "in_can")
    instruction = "throw the box into the trash can"
    vocabulary = {"box": ("box", "trash", "cardboard box"), "trash_can": ("trash can", "bin", "can", "trash bin")}
    graspable = ("box",)

    def _build_room(self, spec) -> None:
        add_room(spec, (-ROOM, ROOM), (-ROOM, ROOM))
        box = _free_body(spec.worldbody, "box", [1.2, 0.0, 0.0])
        _geom(box, "box/geom", mujoco.mjtGeom.mjGEOM_BOX, [BOX_HALF] * 3, pos=[0, 0, BOX_HALF],
              rgba=[0.75, 0.55, 0.3, 1], mass=0.2, friction=[1.0, 0.02, 0.002])
        add_trash_can(spec.worldbody)
        self._add_object("box")
        self._add_object("trash_can")

    def _initialize_episode(self) -> None:
        self._reset_robot()
        rng = self.np_random
        box, can = self._sample_box_xy(rng), self._sample_can_xy(rng)
        self._set_free_pose("box", [*box, 0.0], yaw=rng.uniform(-np.pi, np.pi))
        self.model.body("trash_can").pos = [*can, 0.0]

    @staticmethod
    def _sample_box_xy(rng) -> np.ndarray:
        return np.array([rng.uniform(*BOX_X), rng.uniform(*BOX_Y)])

    @staticmethod
    def _sample_can_xy(rng) -> np.ndarray:
        bearing = np.deg2rad(rng.uniform(*CAN_BEARING))
        dist = rng.uniform(*CAN_DIST)
        return np.clip(dist * np.array([np.cos(bearing), np.sin(bearing)]), -ROOM + 0.4, ROOM - 0.4)

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: where the trash can is."""
        return ("trash_can",)

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` drawn from this task's randomisation (the memoryless belief's guess)."""
        if name == "box":
            yaw = rng.uniform(-np.pi, np.pi)
            return ObjectState(np.array([*self._sample_box_xy(rng), 0.0]),
                               np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        if name == "trash_can":
            return ObjectState(np.array([*self._sample_can_xy(rng), 0.0]))
        raise KeyError(f"{name!r} is not a ThrowTrash object; objects: box, trash_can")

    def held(self) -> bool:
        return self.holding("box")

    def _evaluate(self) -> np.ndarray:
        box, can = self.data.body("box").xipos, self.data.body("trash_can").xpos
        picked = self.held() and box[2] > 0.15 + BOX_HALF
        inside = (np.linalg.norm(box[:2] - can[:2]) < CAN_RADIUS - 0.02 and box[2] < CAN_HEIGHT and not self.held())
        return np.array([picked, inside])
