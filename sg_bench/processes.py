"""Worker processes that cannot outlive the run that spawned them (collection, scene-graph and evaluation pools)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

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


__all__ = ["WATCHDOG_PERIOD_S", "die_with_parent"]
