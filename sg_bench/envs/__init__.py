"""Gymnasium registration of the sg_bench tasks (string entry points: nothing heavy is imported here).

`resolve_env_id` / `make` (in `ids.py`) accept the ids with or without the ``sg_bench/`` prefix.
"""

from gymnasium.envs.registration import register

from sg_bench.envs.ids import make, resolve_env_id

TABLETOP_IDS = (
    "sg_bench/PineappleBowl-v0",
    "sg_bench/FeedAnimals-v0",
    "sg_bench/FeedGiraffe-v0",
    "sg_bench/CleanTable-v0",
)

# Episode limits: about 1.3-1.6x the longest of 100 expert demos (see README), at 15 Hz.
register(id="sg_bench/PineappleBowl-v0", entry_point="sg_bench.envs.tabletop.pineapple_bowl:PineappleBowlEnv",
         max_episode_steps=200)
register(id="sg_bench/FeedAnimals-v0", entry_point="sg_bench.envs.tabletop.feed_animals:FeedAnimalsEnv",
         max_episode_steps=250)
register(id="sg_bench/FeedGiraffe-v0", entry_point="sg_bench.envs.tabletop.feed_giraffe:FeedGiraffeEnv",
         max_episode_steps=450)
register(id="sg_bench/CleanTable-v0", entry_point="sg_bench.envs.tabletop.clean_table:CleanTableEnv",
         max_episode_steps=800)
# The scenarios a task's results are reported per: one env kwarg and its values (the paper reports Clean-Table per
# toy count). Every other task has one scenario, its defaults.
SCENARIO_VALUES = {"CleanTable": ("num_toys", (1, 2, 3))}

SPOT_IDS = ("sg_bench/ThrowTrash-v0", "sg_bench/HeatUpTea-v0", "sg_bench/HeatUpTeaLong-v0")

# Spot runs at 10 Hz; about 1.35x the longest expert demo on either base (with the look-around: ThrowTrash 278,
# HeatUpTea 460 (the side layout, expert revision 3), HeatUpTeaLong 1053 steps; leaderboard/expert_success.jsonl).
register(id="sg_bench/ThrowTrash-v0", entry_point="sg_bench.envs.spot.throw_trash:ThrowTrashEnv",
         max_episode_steps=380)
register(id="sg_bench/HeatUpTea-v0", entry_point="sg_bench.envs.spot.heat_up_tea:HeatUpTeaEnv",
         max_episode_steps=660)
# The same task builder with the cup table much further from the microwave.
register(id="sg_bench/HeatUpTeaLong-v0", entry_point="sg_bench.envs.spot.heat_up_tea:HeatUpTeaEnv",
         kwargs={"cup_distance": (24.0, 28.0), "layout": "behind"}, max_episode_steps=1420)

ALL_IDS = TABLETOP_IDS + SPOT_IDS


def task_name(env_id: str) -> str:
    """``sg_bench/CleanTable-v0`` -> ``CleanTable``."""
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def scenario_kwarg(env_id: str) -> str | None:
    """The env kwarg whose values are `env_id`'s scenarios (``num_toys`` for CleanTable), or None."""
    return SCENARIO_VALUES.get(task_name(env_id), (None, ()))[0]


def scenarios(env_id: str) -> tuple[dict, ...]:
    """The env kwargs of each of `env_id`'s scenarios: ``({"num_toys": 1}, ...)`` for CleanTable, else ``({},)``."""
    key, values = SCENARIO_VALUES.get(task_name(env_id), (None, ()))
    return tuple({key: v} for v in values) or ({},)


def proprio_parts(env_id: str, env_kwargs: dict | None = None) -> tuple[tuple[str, int], ...] | None:
    """(name, size) of each part of `env_id`'s ``proprio`` (`MujocoTaskEnv.proprio_parts`), from a state-mode
    instance; None for an env that does not name them."""
    import gymnasium as gym

    env = gym.make(env_id, obs_mode="state", **dict(env_kwargs or {}))
    try:
        named = getattr(env.unwrapped, "proprio_parts", None)
        return named() if named is not None else None
    finally:
        env.close()


__all__ = ["ALL_IDS", "SCENARIO_VALUES", "SPOT_IDS", "TABLETOP_IDS", "make", "proprio_parts", "resolve_env_id",
           "scenario_kwarg", "scenarios", "task_name"]
