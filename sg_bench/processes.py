"""Worker processes that cannot outlive the run that spawned them (collection, scene-graph and evaluation pools),
and the spawned pool the graph pass and the evaluations share (`run_on_workers`)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

WATCHDOG_PERIOD_S = 0.2
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent_pid: int) -> None:
    """Make this worker die when the process that spawned it dies, however it dies (``kill -9`` included).

    Two mechanisms: on Linux, ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` has the kernel kill us the moment the parent
    exits; everywhere, a daemon thread polls ``os.getppid()`` (which changes when the parent is gone) and
    exits within `WATCHDOG_PERIOD_S`. The check right after ``prctl`` closes the race of a parent that died
    before it was set. A collection worker killed mid-episode leaves only a temporary folder, which the next run
    removes; an evaluation worker leaves at most a cut last line in the results log, which readers skip.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch():
        while True:
            time.sleep(WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="sg-bench-parent-watchdog", daemon=True).start()


_WORKER: dict[str, Any] = {}


def _init_worker(parent_pid: int, factory: Callable[..., Any], args: tuple) -> None:
    """Pool initializer: only what cannot fail for a bad config (the runner is built by the first task, so its
    errors reach the parent with their message instead of breaking the pool)."""
    die_with_parent(parent_pid)
    _WORKER["make"] = (factory, args)


def _call(item: tuple) -> Any:
    runner = _WORKER.get("runner")
    if runner is None:
        factory, args = _WORKER["make"]
        _WORKER["runner"] = runner = factory(*args)
    return runner.run(*item)


def run_on_workers(factory: Callable[..., Any], args: tuple, items: Sequence[tuple], workers: int) -> Iterator[Any]:
    """Yield ``runner.run(*item)`` for every item, in the order they finish, on `workers` spawned processes.

    Each process builds its own ``runner = factory(*args)`` at its first item (an env and a policy, say) and keeps
    it for the next ones; it dies with this process (`die_with_parent`). `factory` and `args` must pickle. The
    first item that raises stops the iteration with its exception: items already running finish, queued ones are
    dropped. Spawned, not forked: a forked MuJoCo / EGL / torch state is not safe to reuse.
    """
    with ProcessPoolExecutor(max(1, min(workers, len(items))), mp_context=get_context("spawn"),
                             initializer=_init_worker, initargs=(os.getpid(), factory, args)) as pool:
        futures = [pool.submit(_call, tuple(item)) for item in items]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()


__all__ = ["WATCHDOG_PERIOD_S", "die_with_parent", "run_on_workers"]
