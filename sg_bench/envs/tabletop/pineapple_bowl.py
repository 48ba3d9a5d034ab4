"""Pineapple-Bowl: put the plush pineapple in the bowl."""

from __future__ import annotations

import numpy as np

from sg_bench.envs.assets import add_bowl, add_pineapple
from sg_bench.envs.base import ObjectState
from sg_bench.envs.tabletop.base import TabletopEnv


class PineappleBowlEnv(TabletopEnv):
    """Pick up the plush pineapple and place it into the bowl.

    **Description.** A plush pineapple and a bowl stand on the table. The wrist camera sees both from the
    start pose; once the gripper is down at the pineapple and lifts it, the bowl is out of view (the camera
    looks at the pineapple in the gripper), so a policy has to remember where the bowl was.

    **What needs memory (measured; `sg-bench memory-demand`, 50 seeds).** bowl out of view 51% of the
    steps, at most 81 steps (5.4 s) at a stretch; observed expert 100%, memoryless 66% (pick 100%, place 66%).

    **Randomizations.** Pineapple xy uniform in x [0.35, 0.55], y [-0.2, 0.2] with a random yaw; bowl xy
    uniform over a wide area, x [0.3, 0.68], y [-0.35, 0.35], at least 0.2 m from the pineapple.

    **Subtasks.** ``pick``: the pineapple is held by both fingers and lifted 5 cm off the table.
    ``place``: the pineapple rests inside the bowl (its centre of mass within the bowl's inner radius and
    below 8 cm, released).

    **Success.** ``place`` (after ``pick``). The episode terminates on success.

    **Version history.** ``v0`` (2026-12-14): the task as released; its dynamics, layout and success have not
    changed since. A change to any of them registers ``-v1`` beside ``-v0``.
    """

    subtask_names = ("pick", "place")
    instruction = "put the pineapple in the bowl"
    vocabulary = {"pineapple": ("pineapple", "plush pineapple", "fruit"), "bowl": ("bowl", "dish")}
    bowl_radius = 0.085
    FRUIT_XY = ((0.35, -0.2), (0.55, 0.2))  # (low, high) corners of the pineapple's xy range
    BOWL_XY = ((0.3, -0.35), (0.68, 0.35))

    def _build_task(self, spec) -> None:
        add_pineapple(spec.worldbody, "pineapple")
        add_bowl(spec.worldbody, "bowl", radius=self.bowl_radius)
        self._add_object("pineapple")
        self._add_object("bowl")

    def _initialize_episode(self) -> None:
        self._reset_robot()
        fruit = self._sample_xy(*self.FRUIT_XY)
        bowl = self._sample_xy(*self.BOWL_XY, avoid=[fruit], min_dist=0.2)
        self._set_free_pose("pineapple", [*fruit, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))
        self.model.body("bowl").pos[:2] = bowl

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: where the bowl is."""
        return ("bowl",)

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` from this task's randomisation (the memoryless belief's guess)."""
        if name == "pineapple":
            yaw = rng.uniform(-np.pi, np.pi)
            return ObjectState(np.array([*rng.uniform(*self.FRUIT_XY), 0.0]),
                               np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
        if name == "bowl":
            return ObjectState(np.array([*rng.uniform(*self.BOWL_XY), self.model.body("bowl").pos[2]]))
        raise KeyError(f"{name!r} is not a PineappleBowl object; objects: pineapple, bowl")

    def in_bowl(self, body: str) -> bool:
        p, c = self.data.body(body).xipos, self.data.body("bowl").xpos
        return bool(np.linalg.norm(p[:2] - c[:2]) < self.bowl_radius - 0.01 and p[2] < 0.08 and not self.holding(body))

    def _evaluate(self) -> np.ndarray:
        return np.array([self.is_lifted("pineapple"), self.in_bowl("pineapple")])
