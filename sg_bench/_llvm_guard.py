"""Keep Mesa's LLVM and triton's LLVM apart in one process (rendering, then training).

Headless rendering through EGL or OSMesa runs Mesa's llvmpipe, and Mesa's loader opens its driver with
``RTLD_GLOBAL``: from then on the system ``libLLVM-*.so`` is in the process's global symbol scope. triton (pulled
in by a CUDA build of torch, which is what ``pip install torch`` resolves) ships ``libtriton.so`` with its own,
different LLVM linked in but its symbols left interposable. Opened *after* Mesa, the library's static
initialisers bind to Mesa's LLVM (``llvm::DebugCounter`` in ``PassBuilder.cpp``) and the process dies with
SIGSEGV on the first ``import triton`` -- which ``torch.optim.Adam`` does on its first use. Opened *before*
Mesa, it binds to itself and both work.

`guard()` opens ``libtriton.so`` once, when ``import sg_bench`` runs, before any GL context exists: plainly if no
LLVM is loaded yet, and with ``RTLD_DEEPBIND`` (the library's own symbols first) if a GL context was made before
sg_bench was imported. Python's later ``import triton`` finds the library already open and reuses it. Nothing
happens when triton is not installed or already loaded; ``SG_BENCH_LLVM_GUARD=0`` turns the guard off. The cost
is ~0.15 s and ~70 MB of resident memory, only on machines that have triton.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import sys
from pathlib import Path

_ENV_SWITCH = "SG_BENCH_LLVM_GUARD"
_loaded: ctypes.CDLL | None = None


def _llvm_already_mapped() -> bool:
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return any("libLLVM" in line for line in maps)
    except OSError:
        return False


def triton_library() -> Path | None:
    """The path of triton's native library if triton is installed, else None (imports nothing)."""
    try:
        spec = importlib.util.find_spec("triton")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "_C" / "libtriton.so"
    return path if path.is_file() else None


def guard() -> str:
    """Open triton's library so it keeps its own LLVM; returns what was done (for tests and logs)."""
    global _loaded
    if _loaded is not None:
        return "already guarded"
    if os.environ.get(_ENV_SWITCH, "1") == "0":
        return f"off ({_ENV_SWITCH}=0)"
    if not sys.platform.startswith("linux"):
        return "not linux"
    if "triton" in sys.modules:
        return "triton already imported"
    path = triton_library()
    if path is None:
        return "triton not installed"
    deep = _llvm_already_mapped()
    mode = os.RTLD_NOW | (os.RTLD_DEEPBIND if deep else 0)
    try:
        _loaded = ctypes.CDLL(str(path), mode=mode)
    except OSError as exc:  # a broken triton install: leave it to torch to report
        return f"could not open {path}: {exc}"
    return "opened with RTLD_DEEPBIND" if deep else "opened before any LLVM"
