"""Clean-Table: put every fruit toy into the drawer, then close the drawer."""

from __future__ import annotations

import mujoco
import numpy as np

from sg_bench.envs.assets import add_apple, add_cabinet, add_pineapple
from sg_bench.envs.assets.objects import add_banana
from sg_bench.envs.base import ObjectState
from sg_bench.envs.tabletop.base import TabletopEnv
from sg_bench.errors import ConfigError

TOYS = ("pineapple", "apple", "banana")
CABINET_X, CABINET_DEPTH, CABINET_WIDTH, CABINET_HEIGHT = 0.66, 0.3, 0.34, 0.2
DRAWER_OPEN = 0.17  # slide position at reset (m)
PARKING = np.array([-0.6, 0.0, -0.38])  # the storage board under the table for toys not used this episode


class CleanTableEnv(TabletopEnv):
    """Put all fruit toys from the table into the open drawer; close the drawer only once the table is clear.

    **Description.** A cabinet with an open drawer stands at one side of the table and one to three fruit toys
    (pineapple, apple, banana) lie on it. A toy dropped into the drawer is out of sight once the camera moves
    on, so a policy has to keep track of which toys it has already stored and must not close the drawer early.

    **What needs memory (measured; `sg-bench memory-demand`, 50 seeds per count, expert revision 2).**
    Each stored toy leaves the view once the camera moves on (a toy is out of view 21-22% of the steps with one
    toy, 40-42% with two, 50-55% with three; at most 328 steps, 21.9 s, at a stretch); 1 toy: observed expert
    100%, memoryless 36% (store_toy_1 46%, close_drawer 36%); 2 toys: observed 100%, memoryless 2% (48% / 6% /
    2%); 3 toys: observed 100%, memoryless 0% (store_toy_1 56%, store_toy_2 12%, store_toy_3 0%, close_drawer
    0%). The expert looks first (a survey of the toy area; see `CleanTableExpert`): revision 1 went straight to
    the toys in the start view, which missed one toy in 21 of 200 three-toy seeds, and stored 90% of 10.

    **Randomizations.** The number of toys (``num_toys`` 1-3, uniform when None), which toys, their xy
    (x [0.28, 0.55], at least 0.3 m in y from the cabinet) and yaw; the cabinet side (left/right, y = +-0.32) with
    4 cm of jitter. Unused toys rest on a board under the table.

    **Subtasks.** ``store_toy_k`` for k = 1..N (N = ``num_toys``, or 3 when it is random): at least
    min(k, toys this episode) toys lie inside the drawer (so with a random count, the unused ones complete with
    the last stored toy). ``close_drawer``: the drawer is closed (slide < 1.5 cm) with every toy inside.

    **Success.** ``close_drawer``. Closing the drawer with a toy left on the table does not count; the drawer can
    be opened again by pulling its handle, as in the real task.

    **Version history.** ``v0`` (2026-12-14): the task as released; its dynamics, layout and success have not
    changed since. A change to any of them registers ``-v1`` beside ``-v0``.
    """

    instruction = "clean the table: put all the fruit toys into the drawer and close the drawer"
    vocabulary = {
        "pineapple": ("pineapple", "fruit", "toy", "fruit toy"),
        "apple": ("apple", "fruit", "toy", "fruit toy"),
        "banana": ("banana", "fruit", "toy", "fruit toy"),
        "cabinet": ("cabinet", "cupboard"),
        "cabinet_drawer": ("drawer",),
    }
    NUM_TOYS = (1, 2, 3)
    CABINET_Y, CABINET_JITTER = 0.32, 0.02  # the cabinet's |y| and its jitter
    TOY_X, TOY_Y, TOY_CLEARANCE = (0.28, 0.55), 0.34, 0.3  # toys: x range, |y| bound, y distance from the cabinet

    def __init__(self, *, num_toys: int | None = None, **kwargs):
        if num_toys is not None and num_toys not in self.NUM_TOYS:
            raise ConfigError(f"num_toys={num_toys!r} is not supported; choose one of {self.NUM_TOYS} or None (random)")
        self.fixed_num_toys = num_toys
        n = num_toys or 3
        self.subtask_names = tuple(f"store_toy_{k}" for k in range(1, n + 1)) + ("close_drawer",)
        self.active_toys: tuple[str, ...] = TOYS[:n]
        self.cabinet_side = 1.0
        super().__init__(**kwargs)

    def _build_task(self, spec) -> None:
        add_pineapple(spec.worldbody, "pineapple")
        add_apple(spec.worldbody, "apple")
        add_banana(spec.worldbody, "banana")
        spec.worldbody.add_geom(name="parking", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.01],
                                pos=list(PARKING - [0, 0, 0.01]), group=4, rgba=[0, 0, 0, 0])
        add_cabinet(spec.worldbody, "cabinet", pos=[CABINET_X, 0.3, 0.0], width=CABINET_WIDTH, depth=CABINET_DEPTH,
                    height=CABINET_HEIGHT, drawer_travel=0.2)
        for name in (*TOYS, "cabinet", "cabinet_drawer"):
            self._add_object(name)

    def _setup(self) -> None:
        super()._setup()
        jid = self.model.joint("cabinet/drawer_slide").id
        self._drawer_qpos = self.model.jnt_qposadr[jid]

    @property
    def drawer_opening(self) -> float:
        return float(self.data.qpos[self._drawer_qpos])

    def _initialize_episode(self) -> None:
        self._reset_robot()
        n = self.fixed_num_toys or int(self.np_random.integers(1, 4))
        order = self.np_random.permutation(len(TOYS))
        self.active_toys = tuple(TOYS[i] for i in sorted(order[:n]))
        self.cabinet_side, cy = self._sample_cabinet(self.np_random)
        self.model.body("cabinet").pos = [CABINET_X, cy, 0.0]
        self.data.qpos[self._drawer_qpos] = DRAWER_OPEN
        placed = []
        low, high = self.toy_area(cy)
        for k, toy in enumerate(TOYS):
            if toy in self.active_toys:
                xy = self._sample_xy(low, high, avoid=placed, min_dist=0.12)
                placed.append(xy)
                self._set_free_pose(toy, [*xy, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))
            else:
                self._set_free_pose(toy, PARKING + [0.0, 0.2 * (k - 1), 0.0])

    def _sample_cabinet(self, rng) -> tuple[float, float]:
        """(side, y) of the cabinet."""
        side = float(rng.choice([-1.0, 1.0]))
        return side, side * self.CABINET_Y + rng.uniform(-self.CABINET_JITTER, self.CABINET_JITTER)

    def toy_area(self, cabinet_y: float) -> tuple[list, list]:
        """Low and high xy corners of where toys lie: `TOY_CLEARANCE` in y from the cabinet's centre line, so the
        hand clears the open drawer's side."""
        if cabinet_y > 0:
            return [self.TOY_X[0], -self.TOY_Y], [self.TOY_X[1], cabinet_y - self.TOY_CLEARANCE]
        return [self.TOY_X[0], cabinet_y + self.TOY_CLEARANCE], [self.TOY_X[1], self.TOY_Y]

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: each toy of this episode (stored or not)."""
        return self.active_toys

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` from this task's randomisation (the memoryless belief's guess): a toy is on
        the table with the chance a toy is used (``num_toys`` / 3, or 2/3 when the count is random), else parked;
        the drawer is open as at reset."""
        _, cy = self._sample_cabinet(rng)
        cabinet = np.array([CABINET_X, cy, 0.0])
        if name == "cabinet":
            return ObjectState(cabinet)
        if name == "cabinet_drawer":
            m = self.model
            axis = m.jnt_axis[m.joint("cabinet/drawer_slide").id]
            return ObjectState(cabinet + m.body("cabinet_drawer").pos + DRAWER_OPEN * axis)
        if name in TOYS:
            used = (self.fixed_num_toys or 2) / len(TOYS)
            yaw = rng.uniform(-np.pi, np.pi)
            pos = np.array([*rng.uniform(*self.toy_area(cy)), 0.0]) if rng.random() < used else PARKING
            return ObjectState(pos, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        raise KeyError(f"{name!r} is not a CleanTable object; objects: {(*TOYS, 'cabinet', 'cabinet_drawer')}")

    def drawer_holds(self, point, drawer_pos) -> bool:
        """`point` lies inside the drawer box with the drawer at `drawer_pos` (the cabinet is not turned)."""
        local = np.asarray(point) - np.asarray(drawer_pos)
        inner = np.array([CABINET_DEPTH / 2 - 0.02, CABINET_WIDTH / 2 - 0.02])
        return bool(np.all(np.abs(local[:2]) < inner) and -0.01 < local[2] < CABINET_HEIGHT - 0.03)

    def in_drawer(self, toy: str) -> bool:
        """The toy's centre lies inside the drawer box and the gripper does not hold it."""
        return self.drawer_holds(self.data.body(toy).xipos, self.data.body("cabinet_drawer").xpos) and \
            not self.holding(toy)

    def _evaluate(self) -> np.ndarray:
        stored = sum(self.in_drawer(t) for t in self.active_toys)
        n_all = len(self.active_toys)
        store = [stored >= min(k, n_all) for k in range(1, len(self.subtask_names))]
        closed = self.drawer_opening < 0.015 and stored == n_all
        return np.array([*store, closed])

    def _state_extras(self) -> np.ndarray:
        return np.array([self.drawer_opening, *[float(t in self.active_toys) for t in TOYS]])

    def _episode_info(self) -> dict:
        return {"num_toys": len(self.active_toys)}

    def scene_state(self) -> dict:
        state = super().scene_state()
        state["active"] = np.array([name in self.active_toys or name.startswith("cabinet")
                                    for name in self.object_names.values()])
        state["drawer_opening"] = self.drawer_opening
        return state
