"""The belief layer: what a scripted expert knows about the task objects, gated by what the cameras saw.

Experts read every object fact (pose, identity, task state such as a door's angle) through a `Belief`, never
from the simulator directly; the robot's own state (base odometry, joints, tcp, what the gripper holds) is
proprioception and stays readable. The knowledge level decides what the belief returns for an object:

- ``"privileged"``: the simulator's true state, always.
- ``"observed"``: the true state while the object is in view of an observation camera (the env's
  ``camera_names``: the wrist camera; Spot's front and hand cameras; never the overview camera); the state at
  the last step it was in view otherwise; ``None`` (unknown) if it was never in view, so the expert must look
  for it.
- ``"memoryless"``: the true state while in view; otherwise a guess drawn from the task's own randomisation
  (the task's ``guess_object(name, rng)``), drawn once per out-of-view stretch: the guess holds while the
  object stays out of view and is redrawn when it leaves the view again.

An object in the gripper counts as in view (it is felt). Visibility is the env's geometric ``in_view``, so the
layer works in state mode. Tasks supply two hooks: ``object_extras(name) -> dict`` (task state of an object
beyond its pose, e.g. the microwave door's angle; optional) and ``guess_object(name, rng) -> ObjectState``
(required for ``"memoryless"``).

`Belief.update()` runs once per control step, before the expert chooses its action; it also keeps, per
object, the steps out of view and the longest out-of-view stretch (`out_of_view_stats`), the first step it was
in view (`first_seen`) and the first step the expert used its state to set a target (`first_use`: any read
through `pos`, `quat`, `yaw` or `extra`; `get` and `known` are for deciding what to do and are not counted).
"""

from __future__ import annotations

import numpy as np

from sg_bench.envs.base import ObjectState

KNOWLEDGE = ("privileged", "observed", "memoryless")


def check_knowledge(knowledge: str) -> str:
    if knowledge not in KNOWLEDGE:
        raise ValueError(f"knowledge={knowledge!r} is not a knowledge level; choose one of {KNOWLEDGE}")
    return knowledge


class Belief:
    """Per-object knowledge of one env at one knowledge level (see the module docstring)."""

    def __init__(self, env, knowledge: str = "privileged"):
        self.env = env
        self.knowledge = check_knowledge(knowledge)
        if knowledge == "memoryless" and not hasattr(env, "guess_object"):
            raise ValueError(f"{type(env).__name__} has no guess_object(name, rng) hook, so knowledge='memoryless' "
                             f"cannot replace its out-of-view objects; add the hook to the task")
        self.names = tuple(env.object_names.values())
        self.reset()

    def reset(self) -> None:
        """Forget everything; call after the env's reset. The guesses' generator is seeded from the episode seed."""
        seed = self.env.np_random_seed
        self.rng = np.random.default_rng([max(int(seed), 0), 7919])
        self._memory: dict[str, ObjectState] = {}
        self._guess: dict[str, ObjectState] = {}
        self.visible = dict.fromkeys(self.names, False)
        self.steps = 0
        self.out_steps = dict.fromkeys(self.names, 0)
        self.longest_out = dict.fromkeys(self.names, 0)
        self._stretch = dict.fromkeys(self.names, 0)
        self.first_seen: dict[str, int] = {}
        self.first_use: dict[str, int] = {}

    # ------------------------------------------------------------ per step
    def update(self) -> None:
        env = self.env
        flags = np.zeros(len(self.names), dtype=bool)
        for cam in env.camera_names:
            flags |= env.in_view(cam)
        self.steps += 1
        for name, seen in zip(self.names, flags, strict=True):
            seen = bool(seen) or self._felt(name)
            self.visible[name] = seen
            if seen:
                self.first_seen.setdefault(name, self.steps)
                self._memory[name] = self._true(name)
                self._guess.pop(name, None)
                self._stretch[name] = 0
            else:
                self.out_steps[name] += 1
                self._stretch[name] += 1
                self.longest_out[name] = max(self.longest_out[name], self._stretch[name])

    def _felt(self, name: str) -> bool:
        return bool(self.env.holding(name))

    def _true(self, name: str) -> ObjectState:
        body = self.env.data.body(name)
        extras = self.env.object_extras(name) if hasattr(self.env, "object_extras") else {}
        return ObjectState(body.xpos.copy(), body.xquat.copy(), extras)

    # ------------------------------------------------------------- queries
    def get(self, name: str) -> ObjectState | None:
        """What the expert knows of `name` now; None when it is unknown (``"observed"``, never seen)."""
        if name not in self.visible:
            raise KeyError(f"{name!r} is not a task object of {type(self.env).__name__}; objects: {self.names}")
        if self.knowledge == "privileged" or self.visible[name]:
            return self._true(name)
        if self.knowledge == "observed":
            return self._memory.get(name)
        if name not in self._guess:  # a new out-of-view stretch: a fresh guess
            self._guess[name] = self.env.guess_object(name, self.rng)
        return self._guess[name]

    def used_before_seen(self) -> dict[str, tuple[int | None, int]]:
        """Objects whose state set a target before any observation camera showed them: name -> (first step in
        view or None, first use). Empty when the expert needed no privileged knowledge."""
        return {n: (self.first_seen.get(n), u) for n, u in self.first_use.items()
                if n not in self.first_seen or self.first_seen[n] > u}

    def noticed(self, name: str) -> bool:
        """Whether the expert is aware of `name` at all: it has been in view (privileged and observed; privileged
        experts choose among noticed objects too, so a demo never goes for an object no camera has shown), or,
        memoryless, always (a guess stands in)."""
        return self.knowledge == "memoryless" or name in self.first_seen

    def known(self, name: str) -> bool:
        return self.get(name) is not None

    def pos(self, name: str) -> np.ndarray:
        return self._require(name).pos

    def quat(self, name: str) -> np.ndarray:
        return self._require(name).quat

    def extra(self, name: str, key: str):
        return self._require(name).extras[key]

    def yaw(self, name: str) -> float:
        q = self.quat(name)
        return float(2.0 * np.arctan2(q[3], q[0]))

    def _require(self, name: str) -> ObjectState:
        self.first_use.setdefault(name, self.steps)
        state = self.get(name)
        if state is None:
            raise LookupError(f"{name!r} has not been in view yet (knowledge='observed'): the expert must look for "
                              f"it before reading its state")
        return state

    def out_of_view_stats(self, name: str, control_hz: float) -> dict:
        """Share of steps `name` was out of view and its longest out-of-view stretch (steps and seconds)."""
        return {"out_of_view_share": self.out_steps[name] / max(self.steps, 1),
                "longest_out_steps": self.longest_out[name],
                "longest_out_s": self.longest_out[name] / control_hz}
