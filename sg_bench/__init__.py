"""sg_bench: a benchmark for robot imitation learning under partial observability.

Importing the package registers the ``sg_bench/<Task>-v0`` gymnasium ids; `sg_bench.make` is `gymnasium.make` that
also takes them without the ``sg_bench/`` prefix. Headless rendering uses EGL unless
``MUJOCO_GL`` is already set (it must be chosen before MuJoCo is first imported).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from sg_bench import _llvm_guard  # noqa: E402

_llvm_guard.guard()  # before any GL context: Mesa's LLVM and triton's must not meet (see the module)

from sg_bench import envs as _envs  # noqa: E402,F401  (registers the env ids)
from sg_bench._version import __version__  # noqa: E402
from sg_bench.envs import make, resolve_env_id  # noqa: E402

__all__ = ["__version__", "make", "resolve_env_id"]
