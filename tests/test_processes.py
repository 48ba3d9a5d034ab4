"""The spawned worker pool the graph pass and the evaluators share (sg_bench.processes.run_on_workers)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sg_bench.processes import run_on_workers


class Runner:
    """Built once per worker process at its first item; says which process and which build ran each item."""

    builds = 0

    def __init__(self, tag: str):
        type(self).builds += 1
        self.tag, self.build = tag, type(self).builds

    def run(self, k: int) -> tuple:
        if k < 0:
            raise ValueError(f"item {k} is negative")
        time.sleep(0.05)
        return self.tag, k, os.getpid(), self.build


def test_every_item_runs_once_on_workers_that_build_their_runner_once():
    results = list(run_on_workers(Runner, ("t",), [(k,) for k in range(8)], workers=2))
    assert sorted(r[1] for r in results) == list(range(8))
    assert {r[0] for r in results} == {"t"}
    pids = {r[2] for r in results}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {r[3] for r in results} == {1}  # each process built its runner at its first item only


def test_an_item_that_raises_reaches_the_caller_with_its_message():
    with pytest.raises(ValueError, match="item -1 is negative"):
        list(run_on_workers(Runner, ("t",), [(0,), (-1,), (2,)], workers=2))


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_when_their_parent_is_killed(tmp_path):
    """kill -9 of the process that spawned the pool: its workers, busy in an item, are gone within seconds."""
    script = textwrap.dedent("""
        import time
        from sg_bench.processes import run_on_workers

        class Slow:
            def run(self, k):
                time.sleep(60)

        if __name__ == "__main__":
            list(run_on_workers(Slow, (), [(0,), (1,)], workers=2))
    """)
    (tmp_path / "pool.py").write_text(script)
    proc = subprocess.Popen([sys.executable, str(tmp_path / "pool.py")], cwd=tmp_path)
    try:
        deadline = time.time() + 60
        workers = []
        while time.time() < deadline:
            workers = [p for p in _children(proc.pid)
                       if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")]
            if len(workers) == 2:
                break
            time.sleep(0.2)
        assert len(workers) == 2, "two spawned workers were running"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "the killed run's workers are gone"
    finally:
        if proc.poll() is None:
            proc.kill()
