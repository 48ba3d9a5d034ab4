"""Feed-Animals: bring the animal the fruit it eats (pineapple for the giraffe, apple for the chicken)."""

from __future__ import annotations

import numpy as np

from sg_bench.envs.assets import add_apple, add_chicken, add_giraffe, add_pineapple
from sg_bench.envs.base import ObjectState
from sg_bench.envs.tabletop.base import TabletopEnv
from sg_bench.errors import ConfigError

DIET = {"giraffe": "pineapple", "chicken": "apple"}
HIDDEN = np.array([0.0, 0.0, -0.5])  # under the table: never in view


class FeedAnimalsEnv(TabletopEnv):
    """Feed the toy animal on the table the fruit it eats.

    **Description.** A pineapple and an apple lie near the robot; either a giraffe or a chicken stands at the
    far side of the table. The start view shows the animal; once the gripper goes down to the fruit the animal
    is out of view, so a policy has to remember which animal it saw to choose the fruit.

    **What needs memory (measured; `sg-bench memory-demand`, 50 seeds).** chicken out of view 72% of
    the steps, at most 125 steps (8.3 s) at a stretch; giraffe out of view 67% of the steps, at most 86 steps
    (5.7 s) at a stretch; observed expert 100%, memoryless 34% (pick_correct_fruit 100%, deliver 34%).

    **Randomizations.** The animal (giraffe or chicken, 50/50, or fixed with ``animal=``), its xy in
    x [0.62, 0.72], y [-0.25, 0.25] and yaw; the fruits' xy in x [0.3, 0.45], y [-0.25, 0.25], 0.14 m apart.
    The animal not drawn is parked under the table.

    **Subtasks.** ``pick_correct_fruit``: the fruit the animal eats is grasped and lifted 5 cm.
    ``deliver``: that fruit lies on the table (centre of mass below 6 cm), released, within 0.15 m (xy) of the animal.

    **Success.** ``deliver``. Picking the wrong fruit is not a failure by itself, but bringing it to the animal
    never counts.

    **Version history.** ``v0`` (2026-12-14): the task as released; its dynamics, layout and success have not
    changed since. A change to any of them registers ``-v1`` beside ``-v0``.
    """

    subtask_names = ("pick_correct_fruit", "deliver")
    instruction = "feed the animal the fruit it eats: the giraffe eats the pineapple, the chicken eats the apple"
    vocabulary = {
        "pineapple": ("pineapple", "fruit"),
        "apple": ("apple", "fruit"),
        "giraffe": ("giraffe", "animal", "toy animal"),
        "chicken": ("chicken", "hen", "animal", "toy animal"),
    }
    ANIMALS = ("giraffe", "chicken")
    ANIMAL_XY = ((0.62, -0.25), (0.72, 0.25))  # (low, high) corners of the animal's xy range
    FRUIT_XY = ((0.3, -0.25), (0.45, 0.25))
    deliver_radius = 0.15

    def __init__(self, *, animal: str | None = None, **kwargs):
        if animal is not None and animal not in self.ANIMALS:
            raise ConfigError(f"animal={animal!r} is not supported; choose one of {self.ANIMALS} or None (random)")
        self.fixed_animal = animal
        self.animal = animal or "giraffe"
        super().__init__(**kwargs)

    def _build_task(self, spec) -> None:
        add_pineapple(spec.worldbody, "pineapple")
        add_apple(spec.worldbody, "apple")
        add_giraffe(spec.worldbody, "giraffe", pos=HIDDEN)
        add_chicken(spec.worldbody, "chicken", pos=HIDDEN)
        for name in ("pineapple", "apple", "giraffe", "chicken"):
            self._add_object(name)

    @property
    def target_fruit(self) -> str:
        return DIET[self.animal]

    def _initialize_episode(self) -> None:
        self._reset_robot()
        self.animal = self.fixed_animal or self.ANIMALS[int(self.np_random.integers(2))]
        a = self._sample_xy(*self.ANIMAL_XY)
        f1 = self._sample_xy(*self.FRUIT_XY)
        f2 = self._sample_xy(*self.FRUIT_XY, avoid=[f1], min_dist=0.14)
        self._set_free_pose("pineapple", [*f1, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))
        self._set_free_pose("apple", [*f2, 0.0], yaw=self.np_random.uniform(-np.pi, np.pi))
        for name in self.ANIMALS:
            self.model.body(name).pos = [*a, 0.0] if name == self.animal else HIDDEN
        yaw = self.np_random.uniform(-np.pi, np.pi)
        self.model.body(self.animal).quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]

    def decisive_objects(self) -> tuple[str, ...]:
        """What a policy must remember: the animal (which one it is, and where to deliver)."""
        return (self.animal,)

    def guess_object(self, name: str, rng) -> ObjectState:
        """A plausible state of `name` from this task's randomisation (the memoryless belief's guess): an animal
        is guessed standing on the table (where the expert looks for it), at a random place and yaw."""
        if name not in self.object_names.values():
            raise KeyError(f"{name!r} is not a FeedAnimals object; objects: {list(self.object_names.values())}")
        yaw = rng.uniform(-np.pi, np.pi)
        xy = rng.uniform(*(self.ANIMAL_XY if name in self.ANIMALS else self.FRUIT_XY))
        return ObjectState(np.array([*xy, 0.0]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))

    def delivered(self, fruit: str) -> bool:
        p, a = self.data.body(fruit).xipos, self.data.body(self.animal).xpos
        return bool(np.linalg.norm(p[:2] - a[:2]) < self.deliver_radius and p[2] < 0.06 and not self.holding(fruit))

    def _evaluate(self) -> np.ndarray:
        fruit = self.target_fruit
        return np.array([self.is_lifted(fruit), self.delivered(fruit)])

    def _state_extras(self) -> np.ndarray:
        return np.array([float(self.animal == "giraffe")])

    def _episode_info(self) -> dict:
        return {"animal": self.animal}
