"""The memory probe of each task: which subtask needs memory, of which object, and for how long it was out of view.

For every task, `MEMORY_PROBES` names the subtask whose success depends on remembering; the objects to remember are
the task's own ``decisive_objects()`` (one source with the knowledge-gated experts' memory-demand figures).
`OutOfViewProbe` is a `run_episode` hook that reads the ground-truth in-view flags (`env.unwrapped.in_view`, every
camera of the task) after the reset and after every step and records the **out-of-view stretch**: the longest run of
consecutive steps during which the decisive object was in no camera's view, counted from the first step it was seen
until the probed subtask completed (or the episode ended). ``None`` when the object was never seen (then the policy
had nothing to remember). With several objects (Clean-Table's toys; HeatUpTea's door and cup) the stretch is the
longest over them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sg_bench.errors import ConfigError


@dataclass(frozen=True)
class MemoryProbe:
    subtask: str
    """The subtask that needs the memory."""
    why: str
    """One line for the leaderboard page."""


MEMORY_PROBES: dict[str, MemoryProbe] = {
    "PineappleBowl": MemoryProbe("place", "the bowl leaves the wrist view once the pineapple is lifted"),
    "FeedAnimals": MemoryProbe("pick_correct_fruit", "the animal is seen only at the start"),
    "FeedGiraffe": MemoryProbe("place", "the giraffe's level is seen only while scanning the shelf"),
    "CleanTable": MemoryProbe("close_drawer", "which toys are already in the drawer (out of view once stored)"),
    "ThrowTrash": MemoryProbe("in_can", "the trash can is behind the robot while it picks the box"),
    "HeatUpTea": MemoryProbe("cup_in_microwave", "where the oven is and how far its door was opened, while fetching "
                                                 "the cup and coming back along the counter"),
    "HeatUpTeaLong": MemoryProbe("cup_in_microwave", "how far the door was opened, while fetching the far cup"),
}


class OutOfViewProbe:
    """`run_episode` hooks (``on_reset``, ``on_step``) measuring the decisive object's out-of-view stretch in `env`
    (any wrapper stack around an sg_bench task); one instance serves episode after episode."""

    def __init__(self, env, task: str):
        if task not in MEMORY_PROBES:
            raise ConfigError(f"no memory probe for task {task!r}; probes exist for {sorted(MEMORY_PROBES)}")
        self.task = task
        self.probe = MEMORY_PROBES[task]
        self.base = env.unwrapped

    def on_reset(self, obs, info) -> None:
        base = self.base
        names = tuple(base.decisive_objects())
        index = {name: k for k, name in base.object_names.items()}
        missing = [n for n in names if n not in index]
        if missing:
            raise ConfigError(f"{self.task}: memory-probe objects {missing} are not task objects "
                             f"{sorted(index)}; fix MEMORY_PROBES")
        self.ids = np.array([index[n] - 1 for n in names])
        self.sub = list(info["subtask_names"]).index(self.probe.subtask)
        self.seen = np.zeros(len(names), bool)
        self.run = np.zeros(len(names), int)
        self.longest = np.zeros(len(names), int)
        self.finished = False
        self._observe(info)

    def on_step(self, step) -> None:
        self._observe(step.info)

    def _observe(self, info) -> None:
        if self.finished:
            return
        if info["subtask_success"][self.sub]:
            self.finished = True
            return
        visible = np.zeros(len(self.ids), bool)
        for cam in self.base.camera_names:
            visible |= self.base.in_view(cam)[self.ids]
        self.seen |= visible
        self.run = np.where(visible, 0, self.run + self.seen)
        self.longest = np.maximum(self.longest, self.run)

    def result(self) -> dict:
        """``memory_subtask``, ``memory_object``, ``out_of_view_steps`` (None if never seen) for the episode row."""
        stretch = int(self.longest[self.seen].max()) if self.seen.any() else None
        names = [self.base.object_names[int(i) + 1] for i in self.ids]
        return {"memory_subtask": self.probe.subtask, "memory_object": "+".join(names), "out_of_view_steps": stretch}


__all__ = ["MEMORY_PROBES", "MemoryProbe", "OutOfViewProbe"]
