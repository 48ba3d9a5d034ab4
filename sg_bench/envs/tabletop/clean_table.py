"""Clean-Table: put every fruit toy into the drawer, then close the drawer."""

from __future__ import annotations

import mujoco
import numpy as np

from sg_bench.envs.assets import add_apple, add_cabinet, add_pineapple
from sg_bench.envs.assets.objects import add_banana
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

    **Randomizations.** The number of toys (``num_toys`` 1-3, uniform when None), which toys, their xy (x [0.28, 0.55], at least 0.3 m in y from the cabinet) and
    yaw; the cabinet side (left/right, y = +-0.32) with 4 cm of jitter. Unused toys rest on a board under the table.

    **Subtasks.** ``store_toy_k`` for k = 1..N (N = ``num_toys``, or 3 when it is random): at least
    min(k, toys this episode) toys lie inside the drawer (so with a random count, the unused ones complete with
    the last stored toy). ``close_drawer``: the drawer is closed (slide < 1.5 cm) with every toy inside.

    **Success.** ``close_drawer``. Closing the drawer with a toy left on the table does not count; the drawer can
    be opened again by pulling its handle, as in the real task.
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
        spec.worldbody.add_geom(name="parking", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.01], pos=list(PARKING - [0, 0, 0.01]),
                                group=4, rgba=[0, 0, 0, 0])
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
        self.cabinet_side = float(self.np_random.choice([-1.0, 1.0]))
        cy = self.cabinet_side * 0.32 + self.np_random.uniform(-0.02, 0.02)
        self.model.body("cabinet").pos = [CABINET_X, cy, 0.0]
        self.data.qpos[self._drawer_qpos] = DRAWER_OPEN
        placed = []
        # Toys stay 0.3 m (in y) from the cabinet's centre line, so the hand clears the open drawer's side.
        y_lo, y_hi = (-0.34, cy - 0.3) if self.cabinet_side > 0 else (cy + 0.3, 0.34)
        for k, toy in enumerate(TOYS):
            if toy in self.active_toys:
                xy = self._sample_xy([0.28, y_lo], [0.55, y_hi], avoid=placed, min_dist=0.12)
                placed.append(xy)
                self._set_free_pose(toy, [*xy, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))
            else:
                self._set_free_pose(toy, PARKING + [0.0, 0.2 * (k - 1), 0.0])

    def in_drawer(self, toy: str) -> bool:
        """The toy's centre lies inside the drawer box (in the drawer's frame) and the gripper does not hold it."""
        drawer = self.data.body("cabinet_drawer")
        local = drawer.xmat.reshape(3, 3).T @ (self.data.body(toy).xipos - drawer.xpos)
        inner = np.array([CABINET_DEPTH / 2 - 0.02, CABINET_WIDTH / 2 - 0.02])
        return bool(np.all(np.abs(local[:2]) < inner) and -0.01 < local[2] < CABINET_HEIGHT - 0.03
                    and not self.is_grasped(toy))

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
