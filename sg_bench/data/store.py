"""The episode store: one zarr v3 group per episode, written under a temporary name and renamed when complete.

Layout (``zarr.json`` files omitted)::

    DATASET/                    root group; attrs: format, env id/version/kwargs, image size, package, commit
      episodes/ep_000017/       successful demos (what training reads by default)
      failures/ep_000003/       failed demos, kept apart and counted
      episodes/.tmp-ep_...      an episode in flight (a killed collection leaves one; it is removed on resume)

Each episode group holds, per step t = 0..T-1 (the observation *before* action t): ``action`` (T, A);
``proprio``; for every camera ``{cam}_rgb``, ``_depth``, ``_segmentation``, ``_intrinsics``, ``_extrinsics``;
``subtask_success`` (T, S) bool (after the step); ``object_pos``/``object_quat`` (T, K, ...), ``in_view`` (T, C, K);
``sim_state`` (T, n) = MuJoCo's full physics state, so observations can be re-rendered at another size; for
Spot ``mode_raw`` (T,) and ``mode_smoothed`` (T,) (the supplement's sigmoid-smoothed mode target); and
attrs: seed, success, steps, subtask names and final success, episode info, expert, wall time.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "sg_bench.episodes/1"
EPISODES, FAILURES = "episodes", "failures"
TMP_PREFIX = ".tmp-"


class StoreError(RuntimeError):
    """A store that cannot be used as asked: corrupt, half-written, from another env version, or mismatched."""


def _zarr():
    try:
        import zarr
    except ImportError as exc:  # pragma: no cover - zarr is a dependency of the data extra
        raise ImportError("the episode store needs zarr>=3: pip install 'sg-bench[data]'") from exc
    return zarr


def episode_name(seed: int) -> str:
    return f"ep_{seed:06d}"


def _chunks(shape: tuple[int, ...], dtype) -> tuple[int, ...]:
    """About 1 MB chunks along time; images chunk a few frames together."""
    per_step = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize or 1
    steps = int(max(1, min(shape[0], (1 << 20) // per_step)))
    return (steps, *shape[1:])


class EpisodeStore:
    """A dataset of episodes on disk.

    Args:
        path: the dataset folder.
        meta: dataset metadata (env id, version, kwargs, image size...) when creating or appending; on an
            existing store every key given must match what the store holds.
        mode: ``"r"`` read only, ``"a"`` create or append, ``"w"`` create, refusing an existing non-empty
            store unless `overwrite`.
    """

    def __init__(self, path: str | os.PathLike, meta: dict[str, Any] | None = None, mode: str = "r",
                 overwrite: bool = False):
        if mode not in ("r", "a", "w"):
            raise ValueError(f"mode={mode!r}: use 'r', 'a' or 'w'")
        self.path = Path(path)
        zarr = _zarr()
        exists = (self.path / "zarr.json").exists()
        if mode == "r" and not exists:
            raise StoreError(f"{self.path} is not an sg_bench episode store (no zarr.json); collect one with "
                             "`sg-bench collect --out PATH`")
        if mode == "w" and self.path.exists() and any(self.path.iterdir()):
            if not overwrite:
                raise StoreError(f"{self.path} exists and is not empty; pass --overwrite to replace it, or choose "
                                 "another --out")
            shutil.rmtree(self.path)
            exists = False
        if exists:
            try:
                self.root = zarr.open_group(str(self.path), mode="r" if mode == "r" else "a")
                attrs = dict(self.root.attrs)
            except Exception as exc:  # noqa: BLE001 - zarr raises many kinds
                raise StoreError(f"{self.path}: the store's root metadata is unreadable ({exc}); it is corrupt") from exc
            if attrs.get("format") != FORMAT:
                raise StoreError(f"{self.path} has format {attrs.get('format')!r}, this sg_bench reads {FORMAT!r}")
            for key, value in (meta or {}).items():
                if json.dumps(attrs.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
                    raise StoreError(
                        f"{self.path} was collected with {key}={attrs.get(key)!r}, not {value!r}; collect into "
                        "another --out, or pass --overwrite to replace it"
                    )
            self.meta = attrs
        else:
            if mode == "r":
                raise StoreError(f"{self.path} does not exist")
            self.path.mkdir(parents=True, exist_ok=True)
            self.root = zarr.open_group(str(self.path), mode="w")
            self.meta = {"format": FORMAT, **(meta or {})}
            self.root.attrs.update(self.meta)
            for sub in (EPISODES, FAILURES):
                self.root.create_group(sub)
        self.mode = mode

    # -------------------------------------------------------------- listing
    def episodes(self, split: str = EPISODES) -> list[str]:
        folder = self.path / split
        if not folder.is_dir():
            return []
        return sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith(TMP_PREFIX))

    def seeds_done(self) -> set[int]:
        return {int(n.split("_")[1]) for split in (EPISODES, FAILURES) for n in self.episodes(split)}

    def in_flight(self) -> list[Path]:
        return [p for split in (EPISODES, FAILURES) for p in (self.path / split).glob(f"{TMP_PREFIX}*")]

    def remove_in_flight(self) -> int:
        """Delete episodes a killed collection left half-written; returns how many."""
        stale = self.in_flight()
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)
        return len(stale)

    # ------------------------------------------------------------- writing
    def write_episode(self, seed: int, arrays: dict[str, np.ndarray], attrs: dict[str, Any], success: bool) -> Path:
        """Write one episode atomically: a temporary group, then one rename."""
        if self.mode == "r":
            raise StoreError(f"{self.path} is open read-only")
        zarr = _zarr()
        split = EPISODES if success else FAILURES
        name = episode_name(seed)
        final = self.path / split / name
        if final.exists():
            raise StoreError(f"{final} already exists: seed {seed} was collected before")
        tmp = self.path / split / f"{TMP_PREFIX}{name}-{os.getpid()}"
        group = zarr.open_group(str(tmp), mode="w")
        for key, value in arrays.items():
            value = np.asarray(value)
            arr = group.create_array(key, shape=value.shape, dtype=value.dtype, chunks=_chunks(value.shape, value.dtype))
            arr[...] = value
        group.attrs.update({"seed": int(seed), "success": bool(success), **attrs})
        os.rename(tmp, final)
        return final

    # ------------------------------------------------------------- reading
    def open_episode(self, name: str, split: str = EPISODES):
        zarr = _zarr()
        path = self.path / split / name
        try:
            group = zarr.open_group(str(path), mode="r")
            _ = dict(group.attrs)["steps"]
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{path}: episode metadata is unreadable or incomplete ({exc}); the store is corrupt: "
                             "delete that episode folder and rerun the collection to redo it") from exc
        return group

    def read_array(self, name: str, key: str, split: str = EPISODES, sel=slice(None)) -> np.ndarray:
        group = self.open_episode(name, split)
        try:
            return np.asarray(group[key][sel])
        except KeyError:
            raise StoreError(f"{self.path / split / name} has no array {key!r}; arrays: {sorted(group.array_keys())}") from None
        except Exception as exc:  # noqa: BLE001
            raise StoreError(f"{self.path / split / name}/{key}: unreadable chunk ({exc}); the store is corrupt: "
                             "delete that episode folder and rerun the collection to redo it") from exc

    def summary(self) -> dict[str, Any]:
        ok, failed = self.episodes(EPISODES), self.episodes(FAILURES)
        steps = sum(int(self.open_episode(n).attrs["steps"]) for n in ok)
        size = sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())
        return {"episodes": len(ok), "failures": len(failed), "steps": steps,
                "success_rate": len(ok) / max(len(ok) + len(failed), 1), "bytes": size,
                "in_flight": len(self.in_flight()), "env_id": self.meta.get("env_id")}
