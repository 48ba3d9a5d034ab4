"""Feed-Giraffe: find the giraffe on the bookshelf and put the pineapple on its level."""

from __future__ import annotations

import numpy as np

from sg_bench.envs.assets import add_bookshelf, add_giraffe, add_pineapple
from sg_bench.envs.assets.objects import bookshelf_level_heights
from sg_bench.envs.base import ObjectState
from sg_bench.envs.tabletop.base import TabletopEnv
from sg_bench.errors import ConfigError

SHELF_FRONT, SHELF_DEPTH, SHELF_WIDTH = 0.47, 0.4, 0.5
STEP, LIP = 0.16, 0.085  # level spacing (height) and the depth of each level's open front lip


class FeedGiraffeEnv(TabletopEnv):
    """Scan the bookshelf for the giraffe, then place the pineapple on the giraffe's level.

    **Description.** A stepped three-level bookshelf stands at the far side of the table, facing the robot.
    Each level has an open front lip and a covered part under the next board; the giraffe stands in the covered
    part of one level, so it can be seen only by looking into the shelf from the front, never from above. From
    the start pose the wrist camera looks down at the table and sees the pineapple and the shelf's boards, not the
    giraffe: the robot has to turn the camera to the shelf and scan it, remember the level, pick up the pineapple
    (the shelf is then out of view) and put it on that level's lip.

    **What needs memory (measured; `sg-bench memory-demand`, 50 seeds).** giraffe out of view 89% of
    the steps, at most 429 steps (28.6 s) at a stretch; observed expert 98%, memoryless 36% (locate 100%, pick
    98%, place 36%; chance is 1/3).

    **Randomizations.** Giraffe level (uniform over 3, or fixed with ``level=``), its xy inside the covered
    part and its yaw; shelf y in [-0.1, 0.1]; pineapple xy in x [0.3, 0.42], y [-0.2, 0.2].

    **Subtasks.** ``locate``: the giraffe has been in the wrist camera's view (projection + occlusion test).
    ``pick``: the pineapple is grasped and lifted 5 cm off the table.
    ``place``: the pineapple rests, released, on the giraffe's level.

    **Success.** ``place`` after ``locate`` and ``pick``. A pineapple on another level never counts.

    **Version history.** ``v0`` (2026-12-14): the task as released; its dynamics, layout and success have not
    changed since. A change to any of them registers ``-v1`` beside ``-v0``.
    """

    subtask_names = ("locate", "pick", "place")
    instruction = "find the giraffe on the bookshelf and put the pineapple on the same shelf level"
    vocabulary = {
        "giraffe": ("giraffe", "toy giraffe", "animal"),
        "pineapple": ("pineapple", "fruit"),
        "bookshelf": ("bookshelf", "shelf", "bookcase"),
    }
    LEVELS = (0, 1, 2)
    SHELF_Y = (-0.1, 0.1)  # range of the shelf's y
    FRUIT_XY = ((0.3, -0.2), (0.42, 0.2))  # (low, high) corners of the pineapple's xy range
    start_tcp = np.array([0.28, 0.0, 0.36])  # looks down at the table: no level's covered part is in view

    def __init__(self, *, level: int | None = None, **kwargs):
        if level is not None and level not in self.LEVELS:
            raise ConfigError(f"level={level!r} is not supported; choose one of {self.LEVELS} or None (random)")
        self.fixed_level = level
        self.level = 0 if level is None else level
        self.shelf_y = 0.0
        super().__init__(**kwargs)

    def _build_task(self, spec) -> None:
        add_pineapple(spec.worldbody, "pineapple")
        add_bookshelf(spec.worldbody, "bookshelf", pos=[SHELF_FRONT, 0.0, 0.0], width=SHELF_WIDTH, depth=SHELF_DEPTH,
                      step=STEP, lip=LIP)
        add_giraffe(spec.worldbody, "giraffe")
        for name in ("pineapple", "bookshelf", "giraffe"):
            self._add_object(name)

    @property
    def level_heights(self) -> np.ndarray:
        return bookshelf_level_heights(3, STEP)

    def lip_center(self, level: int, shelf_y: float | None = None) -> np.ndarray:
        """World xyz of the middle of a level's open lip (on its surface), with the shelf at `shelf_y` (default:
        where it is)."""
        y = self.shelf_y if shelf_y is None else shelf_y
        return np.array([SHELF_FRONT + LIP * (level + 0.5), y, self.level_heights[level]])

    def level_at(self, z: float) -> int:
        """The level whose board is nearest below height `z` (a giraffe's feet stand on it)."""
        return int(np.argmin(np.abs(self.level_heights - z)))

    def _initialize_episode(self) -> None:
        self._reset_robot()
        rng = self.np_random
        self.level = self.fixed_level if self.fixed_level is not None else int(rng.integers(3))
        self.shelf_y = float(rng.uniform(*self.SHELF_Y))
        self.model.body("bookshelf").pos = [SHELF_FRONT, self.shelf_y, 0.0]
        pos, quat = self._sample_giraffe(rng, self.level, self.shelf_y)
        self.model.body("giraffe").pos = pos
        self.model.body("giraffe").quat = quat
        fruit = self._sample_xy(*self.FRUIT_XY)
        self._set_free_pose("pineapple", [*fruit, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))

    def _sample_giraffe(self, rng, level: int, shelf_y: float) -> tuple[np.ndarray, np.ndarray]:
        # Deep under the next board; on the bottom level deeper still, out of the start view's steepest rays.
        depth = rng.uniform(0.11, 0.14) if level == 0 else rng.uniform(0.05, 0.07)
        gx = SHELF_FRONT + LIP * (level + 1) + depth
        gy = shelf_y + rng.uniform(-0.15, 0.15)
        yaw = rng.uniform(-np.pi, np.pi)
        return np.array([gx, gy, self.level_heights[level]]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: the giraffe (its level)."""
        return ("giraffe",)

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` from this task's randomisation (the memoryless belief's guess)."""
        if name == "giraffe":
            level = self.fixed_level if self.fixed_level is not None else int(rng.integers(3))
            return ObjectState(*self._sample_giraffe(rng, level, float(rng.uniform(*self.SHELF_Y))))
        if name == "bookshelf":
            return ObjectState(np.array([SHELF_FRONT, rng.uniform(*self.SHELF_Y), 0.0]))
        if name == "pineapple":
            yaw = rng.uniform(-np.pi, np.pi)
            return ObjectState(np.array([*rng.uniform(*self.FRUIT_XY), 0.0]),
                               np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        raise KeyError(f"{name!r} is not a FeedGiraffe object; objects: pineapple, bookshelf, giraffe")

    def shelf_level_of(self, body: str) -> int | None:
        """The level `body`'s centre of mass rests above (inside the shelf), or None outside the shelf."""
        p = self.data.body(body).xipos
        if not (SHELF_FRONT <= p[0] <= SHELF_FRONT + SHELF_DEPTH and abs(p[1] - self.shelf_y) <= SHELF_WIDTH / 2):
            return None
        for k in reversed(self.LEVELS):
            # 1 cm of slack at the board's front edge: a toy whose centre is over the edge rests on the board.
            if p[0] >= SHELF_FRONT + LIP * k - 0.01 and self.level_heights[k] < p[2] < self.level_heights[k] + STEP:
                return k
        return None

    def _evaluate(self) -> np.ndarray:
        located = bool(self.in_view("wrist")[self.object_id("giraffe") - 1])
        placed = self.shelf_level_of("pineapple") == self.level and not self.holding("pineapple")
        return np.array([located, self.is_lifted("pineapple"), placed])

    def _state_extras(self) -> np.ndarray:
        return np.array([float(self.level)])

    def _episode_info(self) -> dict:
        return {"giraffe_level": self.level}
