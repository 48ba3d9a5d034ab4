"""A policy in the shape ``sg-bench evaluate --policy`` takes: copy this file, then replace `act` with your method.

    sg-bench evaluate --policy examples/random_policy.py:make_policy --name random --env PineappleBowl-v0 \
        --episodes 5 --results outputs/random.jsonl

A policy has ``reset(seed)`` (called before each episode with its seed) and ``act(obs, info) -> action``; the
factory gets the env's `PolicySpec` (ids, spaces, instruction) and the ``--policy-kwarg`` values.
"""

import numpy as np

from sg_bench.envs.policy import ObservationSpec


class RandomPolicy:
    """Uniform actions over a fraction `scale` of the action range, seeded per episode."""

    def __init__(self, action_space, scale: float):
        self.low, self.high, self.scale = action_space.low, action_space.high, scale

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info):
        return (self.rng.uniform(self.low, self.high) * self.scale).astype(np.float32)


def make_policy(spec, scale=0.5):
    return RandomPolicy(spec.action_space, float(scale))


# What the policy observes: the wrist camera at 64 px (no scene graph, no privileged state).
make_policy.observation = ObservationSpec(obs_mode="rgbd", image_size=64)
