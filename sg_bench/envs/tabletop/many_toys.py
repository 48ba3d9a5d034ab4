"""A cost scene, not a task: K toy apples on a grid in the wrist camera's start view, every one named."""

from __future__ import annotations

import numpy as np

from sg_bench.envs.assets import add_apple
from sg_bench.envs.tabletop.base import TabletopEnv


class ManyToysEnv(TabletopEnv):
    """K toy apples on a grid in the start view and no task (one subtask, never done): the scene in which the
    benchmarks measure what the scene-graph wrapper costs per step at K objects. Not registered."""

    subtask_names = ("none",)
    instruction = "look at the toys"

    def __init__(self, num_toys: int = 16, **kwargs):
        self.num_toys = num_toys
        self.vocabulary = {f"toy{k}": ("toy",) for k in range(num_toys)}
        super().__init__(**kwargs)

    def _build_task(self, spec):
        for k in range(self.num_toys):
            add_apple(spec.worldbody, f"toy{k}", rgba=(0.2 + 0.05 * k % 0.8, 0.3, 0.6, 1))
            self._add_object(f"toy{k}")

    def _initialize_episode(self):
        self._reset_robot()
        side = int(np.ceil(np.sqrt(self.num_toys)))
        for k in range(self.num_toys):
            r, c = divmod(k, side)
            self._set_free_pose(f"toy{k}", [0.36 + 0.3 * (r + 0.5) / side, -0.22 + 0.44 * (c + 0.5) / side, 0.0])

    def _evaluate(self):
        return np.array([False])
