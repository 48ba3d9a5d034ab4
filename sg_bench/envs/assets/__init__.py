"""Our own object models, built from MuJoCo primitives through MjSpec (no mesh files)."""

from sg_bench.envs.assets.objects import (
    add_apple,
    add_bookshelf,
    add_bowl,
    add_cabinet,
    add_chicken,
    add_giraffe,
    add_pineapple,
)

__all__ = ["add_apple", "add_bookshelf", "add_bowl", "add_cabinet", "add_chicken", "add_giraffe", "add_pineapple"]
