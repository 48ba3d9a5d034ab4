"""Where a training run keeps its checkpoints: ``<run_dir>/checkpoints/ppo_<steps>.zip`` with its
``vecnormalize_<steps>.pkl`` (shared by `train` and `export`)."""

from __future__ import annotations

import re
from pathlib import Path

CKPT_RE = re.compile(r"ppo_(\d+)\.zip$")


def checkpoint_steps(ckpt: Path) -> int:
    return int(CKPT_RE.search(Path(ckpt).name).group(1))


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    ckpts = sorted(Path(run_dir, "checkpoints").glob("ppo_*.zip"), key=checkpoint_steps)
    return ckpts[-1] if ckpts else None


def vecnormalize_path(ckpt: Path) -> Path:
    return ckpt.with_name(ckpt.name.replace("ppo_", "vecnormalize_").replace(".zip", ".pkl"))


def checkpoint_path(run_dir: Path, steps: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"ppo_{steps:012d}.zip"
