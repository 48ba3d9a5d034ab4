"""Where results come from: the git commit of the code a process runs, whether tracked files differed from it, the
machine and the versions. Read once per process (the CLI reads it at start), so every row a long sweep writes
records the code that process loaded, not a HEAD that moved while it ran."""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path
from typing import Any

from sg_bench._version import __version__


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout
    except (OSError, subprocess.CalledProcessError):
        return None


@functools.cache
def _read() -> tuple[tuple[str, Any], ...]:
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no")
    return (("git_commit", commit.strip() if commit else "unknown"),
            ("git_dirty", bool(status.strip()) if status is not None else None),
            ("machine", platform.node()), ("python", platform.python_version()),
            ("sg_bench_version", __version__))


def provenance() -> dict[str, Any]:
    """``git_commit``, ``git_dirty``, ``machine``, ``python``, ``sg_bench_version``, as read at this process's
    first call (a fresh dict each call)."""
    return dict(_read())


def git_commit() -> str:
    """The commit of `provenance` (``unknown`` outside a git checkout)."""
    return provenance()["git_commit"]


__all__ = ["git_commit", "provenance"]
