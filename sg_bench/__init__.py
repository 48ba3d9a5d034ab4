"""sg_bench: a benchmark for robot imitation learning under partial observability.

Importing the package registers the ``sg_bench/<Task>-v0`` gymnasium ids. Headless rendering uses EGL unless
``MUJOCO_GL`` is already set (it must be chosen before MuJoCo is first imported).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from sg_bench import envs as _envs  # noqa: E402,F401  (registers the env ids)

__version__ = "0.1.0"
__all__ = ["__version__"]
