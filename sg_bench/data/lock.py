"""Store locks: one writer at a time, and no new collection while workers of a killed one are still alive.

The writer lock is ``fcntl.flock`` on ``DATASET/.lock``, a file holding the holder's pid, host, start time and
command line. The kernel drops an flock when the process holding it dies, however it dies (``kill -9``
included), so a lock file whose lock can be taken is stale by construction: the new writer takes it over and
reports the old holder. A second live writer is refused at once with the holder's pid.

Collection workers hold a shared flock on ``DATASET/.workers.lock`` for their whole life. A collector, once it
holds the writer lock, waits for an exclusive lock on that file before it touches the episodes, so workers
orphaned by a killed collector (they die with it, see `sg_bench.processes`) can never write beside a new run.

Linux and macOS (``fcntl``); on NFS, flock needs a server with lock support.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from sg_bench.data.errors import StoreError

WRITER_LOCK = ".lock"
WORKERS_LOCK = ".workers.lock"
LOCK_FILES = (WRITER_LOCK, WORKERS_LOCK)


def _read_holder(fd: int) -> dict | None:
    raw = os.pread(fd, 4096, 0)
    try:
        holder = json.loads(raw.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return holder if isinstance(holder, dict) else None


def describe(holder: dict | None) -> str:
    if not holder:
        return "a process that left no record"
    return (f"pid {holder.get('pid')} on {holder.get('host')} (since {holder.get('since')}: "
            f"{holder.get('command', '?')})")


def _busy(folder: Path, holder: dict | None) -> str:
    return (f"{folder} is being written by {describe(holder)}; only one writer at a time: wait for it to finish, "
            "or stop it, then rerun")


class WriterLock:
    """The exclusive writer lock of the store folder `folder`; `took_over` is the record of a stale holder."""

    def __init__(self, folder: str | os.PathLike):
        self.path = Path(folder) / WRITER_LOCK
        self.took_over: dict | None = None
        self._fd: int | None = None

    def acquire(self) -> WriterLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise StoreError(_busy(self.path.parent, holder)) from None
        self.took_over = _read_holder(fd)  # only a dead process can have left a record on an unlocked file
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "since": datetime.now(timezone.utc).isoformat(timespec="seconds"), "command": " ".join(sys.argv)[:300]}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
        self._fd = fd
        return self

    def refuse_if_held(self) -> None:
        """Raise now if a live writer holds the lock; changes nothing (the real check is `acquire`)."""
        try:
            fd = os.open(self.path, os.O_RDWR)
        except FileNotFoundError:
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except BlockingIOError:
            raise StoreError(_busy(self.path.parent, _read_holder(fd))) from None
        finally:
            os.close(fd)

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)  # an empty record: released cleanly, nothing to take over
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None


def hold_worker_lock(folder: str | os.PathLike) -> int:
    """Take the shared workers lock for the life of this process; returns the descriptor (keep it open)."""
    fd = os.open(Path(folder) / WORKERS_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_SH)
    return fd


def _holders(path: Path) -> list[int]:
    """Pids with `path` open (Linux /proc; empty elsewhere)."""
    pids = []
    target = str(path.resolve())
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if any(os.readlink(fd) == target for fd in (proc / "fd").iterdir()):
                pids.append(int(proc.name))
        except OSError:
            continue
    return sorted(pids)


def wait_for_workers(folder: str | os.PathLike, timeout_s: float = 30.0) -> None:
    """Return once no worker of an earlier collection holds the workers lock; raise after `timeout_s`."""
    path = Path(folder) / WORKERS_LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
                return
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pids = [p for p in _holders(path) if p != os.getpid()]
                    raise StoreError(
                        f"workers of an earlier collection (pids {pids or 'unknown'}) still hold {path} after "
                        f"{timeout_s:.1f} s; stop them (kill PID), then rerun") from None
                time.sleep(0.05)
    finally:
        os.close(fd)
