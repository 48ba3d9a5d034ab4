"""Heat-up Tea (and Heat-up Tea Long): open the microwave, fetch the cup, nudge the door open, put the cup in."""

from __future__ import annotations

import mujoco
import numpy as np

from sg_bench.envs.assets.objects import (
    DOOR_THICKNESS,
    add_cup,
    add_microwave,
    add_table,
    microwave_handle,
)
from sg_bench.envs.base import ObjectState
from sg_bench.envs.spot.base import SpotEnv, add_room
from sg_bench.errors import ConfigError

COUNTER_HEIGHT = 0.3  # the oven's interior at the arm's shoulder height, its door across the body's height
TABLE_HEIGHT = 0.5
MW_WIDTH, MW_DEPTH, MW_HEIGHT, MW_WALL = 0.5, 0.4, 0.52, 0.015  # tall: the arm reaches in over a top-grasped cup
CUP_RADIUS, CUP_HEIGHT = 0.04, 0.06  # a wide, low tea cup: sits wholly between the jaws, hard to tip over
OPENED = np.deg2rad(20)  # the door counts as opened beyond this angle
WIDE_OPEN = np.deg2rad(80)  # ...and as pushed wide open (what placing the cup asks for) beyond this one
MW_X, MW_Y, MW_YAW = (1.5, 1.9), (-0.7, 0.7), (-0.25, 0.25)  # microwave counter (front centre ahead of the robot)
CUP_BEARING = np.deg2rad((150, 210))  # layout "behind": direction from the microwave to the cup table (towards -x)
SIDE_DEPTH = -0.5  # layout "side": the cup table's centre this far in front of the microwave's front (its frame's x)
LAYOUTS = ("side", "behind")
CUP_JITTER = 0.06  # the cup stands within this far (m, per axis) of its table's centre
DOOR_OPEN_TO = (35.0, 55.0)  # degrees: how far the experts' arm opens the door (uniform per demo)


def rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


class HeatUpTeaEnv(SpotEnv):
    """Open the microwave, pick up the cup, nudge the door wide open with the body, put the cup inside.

    **Description.** A microwave stands on a counter ahead of Spot, its door closed; a tea cup stands on a small
    table `cup_distance` metres away. The robot walks to the microwave, opens the door part way with the arm
    (pulling the handle to 35-55 degrees, random per demo), walks to the cup and picks it up, comes back, pushes
    the door wide open with its body and places the cup inside. The door stays at the angle it was left (hinge
    friction). The demos look first, as a teleoperator would: the robot turns on the spot until the cup is in
    view, then back to the microwave, so no target is set from an object no camera has shown.

    Two layouts (`layout`):

    - ``"side"`` (Heat-up Tea): the cup table stands along the counter, 2.4-3.2 m to the microwave's right. With
      the cup in hand the robot turns to face the counter and walks sideways along it to the door's free edge,
      then on into the door's inner face. Both cameras look at the counter, so the microwave and its door are out
      of view from the moment the robot turns away after opening the door until the body is beside them: where
      the push line is, where to stop, and where the free edge is (how far the door was opened) come from memory
      of the first subtask, up to 200 steps (20 s) earlier. What the cameras give back before the push is the oven's
      right side wall, in the last 1-1.5 m of the sideways walk; the door itself only once the body is pushing it.
    - ``"behind"`` (Heat-up Tea Long): the cup table 24-28 m behind the robot's start. The long walk back faces
      the microwave, so the door is in view again (small, far off) before the push: this variant's memory is
      where the microwave is over a long walk, not the door angle.

    **What needs memory (measured; `sg-bench memory-demand`, expert revision 3).** HeatUpTea (50
    seeds): microwave_door out of view 63% of the steps, at most 204 steps (20.4 s) at a stretch; cup out of view
    36% of the steps, at most 145 steps (14.5 s); observed expert 100%, memoryless 62% (open_door 98%, pick_cup 92%,
    cup_in_microwave 62%). The memoryless expert is a closed-loop reader of the current view: it walks back to a
    guess of where the oven is and corrects it once the oven's side wall is in view, which is why it still succeeds
    about six times in ten (revision 2, with the oven within +-0.4 m across, 80%). HeatUpTeaLong (50 seeds):
    microwave_door out of view 54% of the steps, at most 438 steps (43.8 s) at a stretch; cup out of view 19%, at
    most 178 steps (17.8 s); observed expert 100%, memoryless 56% (open_door 88%, pick_cup 64%, cup_in_microwave
    56%): here forgetting costs the far cup's pick as much as the door, which is back in view on the walk back.

    **Randomizations.** Microwave counter 1.5-1.9 m ahead, y within +-0.7 m (+-0.4 m before expert revision 3),
    yaw within +-0.25 rad, facing the robot; the cup table at `cup_distance` (uniform in the given range) from the
    microwave's front centre, to its right along the counter 0.5 m out (``side``) or at a bearing of 150-210
    degrees (``behind``); the cup within `CUP_JITTER` (+-6 cm) of the table's centre, random yaw; how far the
    expert's arm opens the door.

    **Subtasks.** ``open_door``: the door is open beyond 20 degrees. ``pick_cup``: the cup is held 4 cm above
    where it stood. ``cup_in_microwave``: the door is pushed open beyond 80 degrees and the cup stands inside the
    microwave (centre within its interior, upright), released. The door's angle is part of the last subtask
    because the instruction asks for it and because the arm can set the cup in past a door at 35-55 degrees (it
    reaches over it): without it, the nudge would be optional.

    **Success.** ``cup_in_microwave`` after ``pick_cup``. The episode terminates on success.

    **Version history.** ``v0``, changed in place before versions were bumped: 2026-12-15 (commits 8041e41,
    b2fb291) the side layout, the blind return, the door pushed wide open as part of ``cup_in_microwave`` and the
    oven placed within +-0.7 m across (no learned results of the older layouts were recorded); 2026-12-18 (commit
    a6f7cf4) the arm's servo targets follow the action at most `ARM_MAX_SPEED` (3 rad/s) and a diverging
    simulation truncates the episode with ``info["sim_unstable"]``. Result rows record the commit they ran at.
    A change from now on registers ``-v1`` beside ``-v0`` (HeatUpTeaLong is the same builder: one history).
    """

    subtask_names = ("open_door", "pick_cup", "cup_in_microwave")
    instruction = "heat up the tea: open the microwave door, bring the cup, push the door wide open, put the cup inside"
    vocabulary = {
        "microwave": ("microwave", "microwave oven", "oven"),
        "microwave_door": ("door", "microwave door"),
        "cup": ("cup", "tea", "mug", "tea cup"),
    }
    graspable = ("cup", "microwave_door")

    def __init__(self, *, cup_distance: tuple[float, float] = (2.4, 3.2), layout: str = "side", **kwargs):
        lo, hi = (float(v) for v in cup_distance)
        if not 2.0 <= lo <= hi <= 40.0:
            raise ConfigError(f"cup_distance={cup_distance!r} must be (low, high) metres with 2 <= low <= high <= 40")
        if layout not in LAYOUTS:
            raise ConfigError(f"layout={layout!r} is not supported; choose one of {LAYOUTS}")
        self.cup_distance, self.layout = (lo, hi), layout
        if layout == "side":  # the cup table along the counter, to the microwave's right (the robot's -y)
            self.room_x = (-1.5, MW_X[1] + 1.0)
            self.room_y = (-(MW_Y[1] + hi + 1.5), 2.5)
        else:  # the microwave near the +x wall, the cup table up to `hi` towards -x
            spread = MW_Y[1] + hi * np.sin(CUP_BEARING[1] - np.pi) + 1.2
            self.room_x = (MW_X[0] - hi - 1.2, MW_X[1] + 1.0)
            self.room_y = (-max(2.5, spread), max(2.5, spread))
        self.floor_half = max(10.0, -self.room_x[0] + 1.0, -self.room_y[0] + 1.0, self.room_y[1] + 1.0)
        super().__init__(**kwargs)

    # ------------------------------------------------------------ build
    def _build_room(self, spec) -> None:
        add_room(spec, self.room_x, self.room_y)
        counter = spec.worldbody.add_body(name="counter", pos=[1.7, 0.0, 0.0])
        # The counter is set back from the microwave's front so the body can reach the door above it.
        counter.add_geom(name="counter/top", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.25, 0.45, COUNTER_HEIGHT / 2],
                         pos=[0.25 - MW_DEPTH / 2 + 0.06, 0, COUNTER_HEIGHT / 2], rgba=[0.45, 0.4, 0.35, 1])
        add_microwave(counter, "microwave", pos=[0, 0, COUNTER_HEIGHT], width=MW_WIDTH, depth=MW_DEPTH,
                      height=MW_HEIGHT)
        add_table(spec.worldbody, "cup_table", pos=[-1.5, 0, 0], height=TABLE_HEIGHT)
        add_cup(spec.worldbody, "cup", pos=[-1.5, 0, TABLE_HEIGHT], radius=CUP_RADIUS, height=CUP_HEIGHT)
        self._add_object("microwave")
        self._add_object("microwave_door")
        self._add_object("cup")

    def _setup(self) -> None:
        super()._setup()
        m = self.model
        self.door_qpos = m.jnt_qposadr[m.joint("microwave/door_hinge").id]
        self.door_dof = m.jnt_dofadr[m.joint("microwave/door_hinge").id]

    def _initialize_episode(self) -> None:
        self._reset_robot()
        rng, m, d = self.np_random, self.model, self.data
        centre, yaw, table = self._sample_layout(rng)
        m.body("counter").pos = [*centre, 0.0]
        m.body("counter").quat = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        m.body("cup_table").pos = [*table, 0.0]
        d.qpos[self.door_qpos] = 0.0
        d.qvel[self.door_dof] = 0.0
        cup = table + rng.uniform(-CUP_JITTER, CUP_JITTER, size=2)
        self._set_free_pose("cup", [*cup, TABLE_HEIGHT], yaw=rng.uniform(-np.pi, np.pi))
        self._cup_start_z = TABLE_HEIGHT

    def _sample_layout(self, rng) -> tuple[np.ndarray, float, np.ndarray]:
        """(microwave centre xy, its yaw, cup table xy) from this task's randomisation."""
        mw = np.array([rng.uniform(*MW_X), rng.uniform(*MW_Y)])
        yaw = rng.uniform(*MW_YAW)
        # `mw` is where the microwave's front centre is; the counter body sits at the microwave's centre.
        centre = mw + rot2(yaw) @ [MW_DEPTH / 2, 0.0]
        dist = rng.uniform(*self.cup_distance)
        if self.layout == "side":
            return centre, yaw, mw + rot2(yaw) @ [SIDE_DEPTH, -dist]
        bearing = rng.uniform(*CUP_BEARING)
        return centre, yaw, mw + dist * np.array([np.cos(bearing), np.sin(bearing)])

    # ------------------------------------------------------------ belief hooks
    def object_extras(self, name: str) -> dict:
        """Task state beyond the pose: the door's angle (rad)."""
        return {"angle": self.door_angle()} if name == "microwave_door" else {}

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: the door (its angle, and the microwave's place) and where the cup is."""
        return ("microwave_door", "cup")

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` drawn from this task's randomisation (the memoryless belief's guess); the
        door's angle is drawn from the range the experts open it to."""
        centre, yaw, table = self._sample_layout(rng)
        quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        mw = np.array([*centre, COUNTER_HEIGHT])
        if name == "microwave":
            return ObjectState(mw, quat)
        if name == "microwave_door":
            a = np.deg2rad(rng.uniform(*DOOR_OPEN_TO))
            hinge = mw + np.array([*rot2(yaw) @ self.hinge()[:2], 0.0])
            door = yaw - a  # the door turns about the hinge's -z axis
            return ObjectState(hinge, np.array([np.cos(door / 2), 0.0, 0.0, np.sin(door / 2)]), {"angle": a})
        if name == "cup":
            cup = table + rng.uniform(-CUP_JITTER, CUP_JITTER, size=2)
            cup_yaw = rng.uniform(-np.pi, np.pi)
            return ObjectState(np.array([*cup, TABLE_HEIGHT]),
                               np.array([np.cos(cup_yaw / 2), 0, 0, np.sin(cup_yaw / 2)]))
        raise KeyError(f"{name!r} is not a HeatUpTea object; objects: microwave, microwave_door, cup")

    # ------------------------------------------------------------ queries
    def door_angle(self) -> float:
        return float(self.data.qpos[self.door_qpos])

    def microwave_frame(self) -> tuple[np.ndarray, float]:
        """(xy of the microwave's centre, yaw): its opening faces its local -x."""
        body = self.data.body("microwave")
        return body.xpos[:2].copy(), float(np.arctan2(body.xmat[3], body.xmat[0]))

    def to_microwave(self, p) -> np.ndarray:
        """A world point in the microwave's frame (origin at its bottom centre)."""
        body = self.data.body("microwave")
        return body.xmat.reshape(3, 3).T @ (np.asarray(p) - body.xpos)

    def from_microwave(self, p) -> np.ndarray:
        body = self.data.body("microwave")
        return body.xpos + body.xmat.reshape(3, 3) @ np.asarray(p)

    def hinge(self) -> np.ndarray:
        """The door hinge in the microwave frame."""
        return np.array([-MW_DEPTH / 2 - DOOR_THICKNESS / 2, MW_WIDTH / 2, 0.0])

    def handle(self, angle: float | None = None) -> np.ndarray:
        """The handle bar's centre in the microwave frame with the door at `angle` (default: now)."""
        a = self.door_angle() if angle is None else angle
        c, s = np.cos(-a), np.sin(-a)
        h = microwave_handle(MW_WIDTH, height=MW_HEIGHT)
        return self.hinge() + np.array([c * h[0] - s * h[1], s * h[0] + c * h[1], h[2]])

    def cup_inside(self) -> bool:
        p = self.to_microwave(self.data.body("cup").xpos)
        up = self.data.body("cup").xmat[8]
        inner_x = MW_DEPTH / 2 - MW_WALL - CUP_RADIUS * 0.5
        inner_y = MW_WIDTH / 2 - MW_WALL - CUP_RADIUS * 0.5
        return bool(-MW_DEPTH / 2 < p[0] < inner_x and abs(p[1]) < inner_y and p[2] < 0.05 and up > 0.9)

    def _evaluate(self) -> np.ndarray:
        cup = self.data.body("cup").xpos
        picked = self.holding("cup") and cup[2] > self._cup_start_z + 0.04
        inside = self.cup_inside() and not self.holding("cup") and self.door_angle() > WIDE_OPEN
        return np.array([self.door_angle() > OPENED, picked, inside])

    def grasp_points(self) -> np.ndarray:
        """The door handle's centre, in the world."""
        return self.from_microwave(self.handle())[None]

    def _state_extras(self) -> np.ndarray:
        return np.concatenate([[self.door_angle()], super()._state_extras()])

    def _episode_info(self) -> dict:
        return {"door_angle": self.door_angle()}
