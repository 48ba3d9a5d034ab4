"""The episode store: one zarr v3 group per episode, written under a temporary name and renamed when complete.

Layout (``zarr.json`` files omitted)::

    DATASET/                    root group; attrs: format, env id/version/kwargs, image size, package, commit
      episodes/ep_000017/       successful demos (what training reads by default)
      failures/ep_000003/       failed demos, kept apart and counted
      episodes/.tmp-ep_...      an episode in flight (a killed collection leaves one; it is removed on resume)
      quarantine/episodes/ep_000005/   an episode found damaged and moved aside (its seed is collected again)
      quarantine/log.jsonl      what was moved, when, and why
      .lock, .workers.lock      the writer lock (pid, host, command of the holder) and the workers' lock

Each episode group holds, per step t = 0..T-1 (the observation *before* action t): ``action`` (T, A);
``proprio``; for every camera ``{cam}_rgb``, ``_depth``, ``_segmentation``, ``_intrinsics``, ``_extrinsics``;
``subtask_success`` (T, S) bool (after the step); ``object_pos``/``object_quat`` (T, K, ...), ``in_view`` (T, C, K);
``sim_state`` (T, n) = MuJoCo's full physics state, so observations can be re-rendered at another size; for
Spot ``mode_raw`` (T,) and ``mode_smoothed`` (T,) (the supplement's sigmoid-smoothed mode target); and
attrs: seed, success, steps, subtask names and final success, episode info, expert, wall time,
``checksums`` (per array, the CRC32C of each time chunk's decoded bytes, see `sg_bench.data.integrity`),
``arrays`` (per array, its layout as written: dtype, shape, chunks and the CRC32C of its ``zarr.json``, which holds
the codec) and ``attrs_crc32c`` (the CRC32C of every other attribute, so the record itself cannot change unseen).

Integrity: chunks are zstd frames with zstd's checksum on, every chunk is written (also all-fill-value ones),
and `read_array` (the one way data leaves the store) checks that the episode's attributes match their checksum,
that the array's metadata is the one written (dtype, shape, chunking, codec), that the chunks it needs exist and
that they match their CRC32C before it returns anything; a mismatch raises `DamagedEpisodeError` naming the episode
and array. `episode_length` is the one checked source of an episode's length. Names in ``episodes/`` and
``failures/`` that are not episode folders (``ep_`` and digits) are skipped with a warning (`strays` lists them).
`verify` checks a whole store; `quarantine` moves a damaged episode aside so `collect` redoes its seed.
Writers (mode ``"a"``/``"w"``) hold the store's writer lock (`sg_bench.data.lock`); readers take no lock.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import warnings
import weakref
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from sg_bench.data import integrity
from sg_bench.data.errors import DamagedEpisodeError, StoreError
from sg_bench.data.integrity import Damage
from sg_bench.data.lock import LOCK_FILES, WriterLock

__all__ = ["EpisodeStore", "StoreError", "DamagedEpisodeError", "Damage", "episode_name", "FORMAT"]

FORMAT = "sg_bench.episodes/3"  # 3: each array's layout and the attributes themselves are checksummed too
OLD_FORMATS = {"sg_bench.episodes/1": "format 1 stores carry no checksums",
               "sg_bench.episodes/2": "format 2 stores do not checksum their metadata (dtype, shape, attributes)"}
EPISODES, FAILURES, QUARANTINE = "episodes", "failures", "quarantine"
TMP_PREFIX = ".tmp-"
EPISODE_NAME = re.compile(r"ep_\d{6,}(\.\d+)?")
ATTRS_CHECKSUM = "attrs_crc32c"
_warned_strays: set[tuple[str, str, tuple[str, ...]]] = set()
_ATTRS: dict[tuple[str, int, int], dict[str, Any]] = {}
"""Checked episode attributes read by this process, keyed by the episode's metadata file (path, mtime, size)."""
COMPRESSOR = ZstdCodec(level=0, checksum=True)  # level 0 = zstd's default (3), what zarr picks when not told


def episode_name(seed: int) -> str:
    return f"ep_{seed:06d}"


def attrs_checksum(attrs: dict[str, Any]) -> int:
    """CRC32C of an episode's attributes (all but the checksum itself), in canonical JSON."""
    body = {k: v for k, v in attrs.items() if k != ATTRS_CHECKSUM}
    return integrity.crc32c(json.dumps(body, sort_keys=True, separators=(",", ":"), default=str).encode())


def _chunks(shape: tuple[int, ...], dtype) -> tuple[int, ...]:
    """About 1 MB chunks along time; images chunk a few frames together."""
    per_step = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize or 1
    steps = int(max(1, min(shape[0], (1 << 20) // per_step)))
    return (steps, *shape[1:])


def _fix(path: Path) -> str:
    return (f"move the damaged episodes aside with `sg-bench inspect {path} --verify --quarantine`, then rerun "
            "`sg-bench collect` with the same arguments to collect their seeds again")


class EpisodeStore:
    """A dataset of episodes on disk.

    Args:
        path: the dataset folder.
        meta: dataset metadata (env id, version, kwargs, image size...) when creating or appending; on an
            existing store every key given must match what the store holds (a store that holds no episode at
            all takes the new metadata instead).
        mode: ``"r"`` read only, ``"a"`` create or append, ``"w"`` create, refusing an existing non-empty
            store unless `overwrite`.
        lock: in mode ``"a"``/``"w"``, take the store's writer lock (a second writer is refused with the
            holder's pid). Only collection workers, whose parent holds the lock, pass False.

    A writer releases its lock with `close()` (or as a context manager, or when the object is collected).
    """

    def __init__(self, path: str | os.PathLike, meta: dict[str, Any] | None = None, mode: str = "r",
                 overwrite: bool = False, lock: bool = True):
        if mode not in ("r", "a", "w"):
            raise ValueError(f"mode={mode!r}: use 'r', 'a' or 'w'")
        self.path = Path(path)
        self.mode = mode
        self._open: dict[tuple[str, str], Any] = {}  # episode groups opened by read_array (metadata only)
        self._arrays: dict[tuple[str, str, str], tuple[Any, Any]] = {}  # their zarr arrays (metadata only)
        self.lock = WriterLock(self.path)
        exists = (self.path / "zarr.json").exists()
        if mode == "r" and not exists:
            raise StoreError(f"{self.path} is not an sg_bench episode store (no zarr.json); collect one with "
                             "`sg-bench collect --out PATH`")
        contents = [p for p in self.path.iterdir() if p.name not in LOCK_FILES] if self.path.is_dir() else []
        if mode == "w" and contents and not overwrite:
            raise StoreError(f"{self.path} exists and is not empty; pass --overwrite to replace it, or choose "
                             "another --out")
        if mode == "a" and contents and not exists:
            raise StoreError(f"{self.path} exists, is not empty and is not an sg_bench episode store; choose "
                             "another --out (or pass --overwrite to delete what is there)")
        if mode != "r":
            self.path.mkdir(parents=True, exist_ok=True)
            if lock:
                self.lock.acquire()
                weakref.finalize(self, self.lock.release)
        if mode == "w" and contents:
            for p in contents:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            exists = False
        if exists:
            self._open_existing(meta)
        else:
            self._create(meta)

    def _open_existing(self, meta: dict[str, Any] | None) -> None:
        try:
            self.root = zarr.open_group(str(self.path), mode="r" if self.mode == "r" else "a")
            attrs = dict(self.root.attrs)
        except Exception as exc:  # noqa: BLE001 - zarr raises many kinds
            raise StoreError(f"{self.path}: the store's root metadata is unreadable ({exc}); it is corrupt") from exc
        mismatch = None
        if attrs.get("format") != FORMAT:
            old = OLD_FORMATS.get(attrs.get("format"))
            mismatch = (f"{self.path} has format {attrs.get('format')!r}, this sg_bench reads {FORMAT!r}"
                        + (f" ({old})" if old else "") + "; collect it again with --overwrite")
        for key, value in (meta or {}).items():
            if mismatch is None and json.dumps(attrs.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
                mismatch = (f"{self.path} was collected with {key}={attrs.get(key)!r}, not {value!r}; collect into "
                            "another --out, or pass --overwrite to replace it")
        if mismatch and self.mode == "a" and meta is not None and self._holds_nothing():
            self._create(meta)  # an empty store (a first run that failed) takes the new settings
            return
        if mismatch:
            raise StoreError(mismatch)
        self.meta = attrs

    def _create(self, meta: dict[str, Any] | None) -> None:
        # never zarr's mode "w" on the folder: it clears the folder, lock files included
        if (self.path / "zarr.json").exists():
            self.root = zarr.open_group(str(self.path), mode="a")
        else:
            self.root = zarr.create_group(str(self.path), overwrite=False)
        self.meta = {"format": FORMAT, **(meta or {})}
        self.root.attrs.put(self.meta)
        for sub in (EPISODES, FAILURES):
            self.root.require_group(sub)

    def _holds_nothing(self) -> bool:
        return not any(self.episodes(split) for split in (EPISODES, FAILURES)) and not self.quarantined()

    def close(self) -> None:
        """Release the writer lock (a no-op for readers)."""
        self.lock.release()

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -------------------------------------------------------------- listing
    def episodes(self, split: str = EPISODES) -> list[str]:
        """The complete episodes of `split`, by name. Other folders there (`strays`) are skipped, with a warning
        the first time a store shows them."""
        folder = self.path / split
        if not folder.is_dir():
            return []
        names = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith(TMP_PREFIX))
        strays = tuple(n for n in names if not EPISODE_NAME.fullmatch(n))
        if strays and (str(self.path), split, strays) not in _warned_strays:
            _warned_strays.add((str(self.path), split, strays))
            warnings.warn(f"{folder} holds folder(s) that are not episodes: {list(strays)}; they are skipped (move "
                          "them out of the store to silence this)", stacklevel=2)
        return [n for n in names if n not in strays]

    def strays(self, split: str = EPISODES) -> list[str]:
        """Folders in `split` that are not episodes (not ``ep_`` and digits, not in flight): never read, never
        counted."""
        folder = self.path / split
        if not folder.is_dir():
            return []
        return sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith(TMP_PREFIX)
                      and not EPISODE_NAME.fullmatch(p.name))

    def seeds_done(self) -> set[int]:
        """Seeds with a complete episode (success or failure); quarantined episodes' seeds are not done."""
        return {int(n.split("_")[1].split(".")[0]) for split in (EPISODES, FAILURES) for n in self.episodes(split)}

    def fingerprint(self, names: list[str] | None = None, split: str = EPISODES) -> str:
        """A hash of the dataset's metadata and of episodes `names` of `split` (default: all): name, steps and
        every chunk's checksum, so two stores with the same fingerprint serve the same data."""
        meta = {k: self.meta.get(k) for k in ("env_id", "env_version", "env_kwargs", "image_size", "obs_mode",
                                               "format")}
        eps = []
        for n in self.episodes(split) if names is None else names:
            attrs = self.episode_attrs(n, split)
            eps.append((n, int(attrs["steps"]), attrs.get("checksums")))
        return hashlib.sha256(json.dumps([meta, eps], sort_keys=True, default=str).encode()).hexdigest()[:16]

    def quarantined(self) -> list[str]:
        """``split/name`` of every episode moved aside by `quarantine`."""
        folder = self.path / QUARANTINE
        return sorted(f"{s.name}/{p.name}" for s in folder.iterdir() if s.is_dir()
                      for p in s.iterdir() if p.is_dir()) if folder.is_dir() else []

    def in_flight(self) -> list[Path]:
        return [p for split in (EPISODES, FAILURES) for p in (self.path / split).glob(f"{TMP_PREFIX}*")]

    def remove_in_flight(self) -> int:
        """Delete episodes a killed collection left half-written; returns how many."""
        self._require_writer()
        stale = self.in_flight()
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)
        return len(stale)

    def _require_writer(self) -> None:
        if self.mode == "r":
            raise StoreError(f"{self.path} is open read-only")

    # ------------------------------------------------------------- writing
    def write_episode(self, seed: int, arrays: dict[str, np.ndarray], attrs: dict[str, Any], success: bool) -> Path:
        """Write one episode atomically: a temporary group, then one rename. Records each array's checksums."""
        self._require_writer()
        split = EPISODES if success else FAILURES
        name = episode_name(seed)
        final = self.path / split / name
        if final.exists():
            raise StoreError(f"{final} already exists: seed {seed} was collected before")
        tmp = self.path / split / f"{TMP_PREFIX}{name}-{os.getpid()}"
        group = zarr.open_group(str(tmp), mode="w")
        checksums, layout = {}, {}
        for key, value in arrays.items():
            value = np.ascontiguousarray(value)
            chunks = _chunks(value.shape, value.dtype)
            arr = group.create_array(key, shape=value.shape, dtype=value.dtype, chunks=chunks,
                                     compressors=COMPRESSOR, config={"write_empty_chunks": True})
            arr[...] = value
            checksums[key] = integrity.block_checksums(value, chunks[0])
            layout[key] = {"dtype": str(value.dtype), "shape": list(value.shape), "chunks": list(chunks),
                           "metadata_crc32c": integrity.crc32c((tmp / key / "zarr.json").read_bytes())}
        record = {"seed": int(seed), "success": bool(success), **attrs,
                  "checksum_algorithm": integrity.ALGORITHM, "checksums": checksums, "arrays": layout}
        lengths = {k: v["shape"][0] for k, v in layout.items()}
        if "steps" in record and any(n != record["steps"] for n in lengths.values()):
            raise StoreError(f"episode {name}: steps={record['steps']} but the arrays have {lengths} steps")
        record[ATTRS_CHECKSUM] = attrs_checksum(record)
        group.attrs.update(record)
        os.rename(tmp, final)
        self._forget(split, name)
        return final

    def _forget(self, split: str, name: str) -> None:
        self._open.pop((split, name), None)
        for k in [k for k in self._arrays if k[:2] == (split, name)]:
            del self._arrays[k]

    def quarantine(self, name: str, split: str = EPISODES, reasons: list[str] | tuple[str, ...] = ()) -> Path:
        """Move episode `split/name` to ``quarantine/split/`` (its seed is then collected again); returns where."""
        self._require_writer()
        src = self.path / split / name
        if not src.is_dir():
            raise StoreError(f"{src} does not exist; episodes: {self.episodes(split)[:10]}")
        dest_dir = self.path / QUARANTINE / split
        dest_dir.mkdir(parents=True, exist_ok=True)
        dest, k = dest_dir / name, 1
        while dest.exists():  # the same seed damaged again after a re-collection
            k += 1
            dest = dest_dir / f"{name}.{k}"
        os.rename(src, dest)
        self._forget(split, name)
        record = {"split": split, "episode": name, "moved_to": str(dest.relative_to(self.path)),
                  "reasons": list(reasons), "time": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        with (self.path / QUARANTINE / "log.jsonl").open("a") as f:
            f.write(json.dumps(record) + "\n")
        return dest

    # ------------------------------------------------------------- reading
    def open_episode(self, name: str, split: str = EPISODES):
        """The episode's zarr group, for its attrs and array shapes. Read data through `read_array`, which
        verifies it; indexing the group's arrays directly bypasses the checks."""
        path = self.path / split / name
        try:
            group = zarr.open_group(str(path), mode="r")
            attrs = dict(group.attrs)
            _ = attrs["steps"]
        except Exception as exc:  # noqa: BLE001
            if not path.is_dir():
                raise StoreError(f"{path} is not an episode of this store; episodes: {self.episodes(split)[:10]}") \
                    from None
            raise self._damaged(split, name, "", f"episode metadata is unreadable or incomplete ({exc})") from exc
        if attrs.get(ATTRS_CHECKSUM) != attrs_checksum(attrs):
            raise self._damaged(split, name, "", "the episode's attributes (its zarr.json) changed since it was "
                                "written (steps, checksums or array records differ from their checksum)")
        return group

    def episode_attrs(self, name: str, split: str = EPISODES) -> dict[str, Any]:
        """The episode's checked attributes (`open_episode`; read-only), remembered per process while its metadata
        file (``zarr.json``, which holds them and their checksum) is unchanged: a sweep's status resolves the
        same stores' budgets and fingerprints for every cell, and opening every episode each time took seconds.
        An episode edited or collected again has a new file, so it is read and checked again."""
        path = os.path.abspath(os.path.join(self.path, split, name))
        try:
            st = os.stat(os.path.join(path, "zarr.json"))
        except OSError:  # a missing file: opening the episode says what is wrong
            return dict(self.open_episode(name, split).attrs)
        key = (path, st.st_mtime_ns, st.st_size)
        if key not in _ATTRS:
            _ATTRS[key] = dict(self.open_episode(name, split).attrs)
        return _ATTRS[key]

    def episode_length(self, name: str, split: str = EPISODES) -> int:
        """The episode's number of steps, from its checked attributes: every reader takes the length from here."""
        return int(self.episode_attrs(name, split)["steps"])

    def read_array(self, name: str, key: str, split: str = EPISODES, sel=slice(None)) -> np.ndarray:
        """Array `key` of episode `split/name`, verified; `sel` indexes it (its first element selects steps).

        Decodes the whole time chunks the selection touches, checks that their files exist and that their
        CRC32C matches the one recorded at write time, then applies `sel`. Raises `DamagedEpisodeError`
        (a `StoreError`) naming the episode and array otherwise.
        """
        group = self._open.get((split, name))
        if group is None:
            group = self._open[(split, name)] = self.open_episode(name, split)
        return self._read(group, name, key, split, sel)

    def _damaged(self, split: str, name: str, key: str, reason: str) -> DamagedEpisodeError:
        return DamagedEpisodeError(Damage(split, name, key, reason), _fix(self.path))

    def _array(self, group, name: str, key: str, split: str):
        cached = self._arrays.get((split, name, key))
        if cached is not None and cached[0] is group:
            return cached[1]
        record = group.attrs.get("arrays", {}).get(key)
        folder = self.path / split / name / key
        if record is None:
            keys = sorted(group.attrs.get("arrays", {}))
            raise StoreError(f"{self.path / split / name}: no array {key!r} was written in this episode (it holds "
                             f"{keys})")
        if not folder.is_dir():
            raise self._damaged(split, name, key, f"the array's folder {key}/ is missing")
        meta_file = folder / "zarr.json"
        if not meta_file.is_file():
            raise self._damaged(split, name, key, f"the array's metadata file {key}/zarr.json is missing")
        if integrity.crc32c(meta_file.read_bytes()) != record["metadata_crc32c"]:
            raise self._damaged(split, name, key, f"the array's metadata ({key}/zarr.json) changed since it was "
                                f"written (written as {record['dtype']} {tuple(record['shape'])}, chunks "
                                f"{tuple(record['chunks'])})")
        try:
            arr = group[key]
        except Exception as exc:  # noqa: BLE001 - an unreadable array zarr.json
            raise self._damaged(split, name, key, f"array metadata unreadable ({exc})") from exc
        if (str(arr.dtype), list(arr.shape), list(arr.chunks)) != (record["dtype"], record["shape"], record["chunks"]):
            raise self._damaged(split, name, key, f"the array reads as {arr.dtype} {arr.shape} chunks {arr.chunks}, "
                                f"written as {record['dtype']} {tuple(record['shape'])} chunks "
                                f"{tuple(record['chunks'])}")
        self._arrays[(split, name, key)] = (group, arr)
        return arr

    def array_layout(self, name: str, key: str, split: str = EPISODES) -> dict[str, Any]:
        """Array `key`'s checked layout (``dtype``, ``shape``, ``chunks``) as written, without reading its data."""
        group = self._open.get((split, name))
        if group is None:
            group = self._open[(split, name)] = self.open_episode(name, split)
        arr = self._array(group, name, key, split)
        return {"dtype": arr.dtype, "shape": tuple(arr.shape), "chunks": tuple(arr.chunks)}

    def array_keys(self, name: str, split: str = EPISODES) -> list[str]:
        """The arrays written in the episode (from its checked record)."""
        group = self._open.get((split, name))
        if group is None:
            group = self._open[(split, name)] = self.open_episode(name, split)
        return sorted(group.attrs["arrays"])

    def _read(self, group, name: str, key: str, split: str, sel=slice(None)) -> np.ndarray:
        arr = self._array(group, name, key, split)
        expected = group.attrs.get("checksums", {}).get(key)
        if expected is None:
            raise self._damaged(split, name, key, "no checksum recorded for this array (not written by the "
                                "collector, or its attrs were rewritten)")
        rows, rest = (sel[0], sel[1:]) if isinstance(sel, tuple) else (sel, ())
        length, per_chunk = arr.shape[0], arr.chunks[0]
        if len(expected) != arr.cdata_shape[0]:
            raise self._damaged(split, name, key, f"{arr.cdata_shape[0]} time chunks where {len(expected)} were "
                                "written (its shape was changed)")
        scalar = isinstance(rows, (int, np.integer))
        first, last = integrity.chunk_range(length, per_chunk, np.array([rows]) if scalar else rows)
        missing = integrity.missing_chunk_files(self.path / split / name / key, arr, first, last)
        if missing:
            raise self._damaged(split, name, key, f"chunk file(s) {missing} missing (they would read as zeros)")
        offset = first * per_chunk
        try:
            block = np.asarray(arr[offset:min(length, last * per_chunk)])
        except Exception as exc:  # noqa: BLE001 - a chunk that does not decode
            raise self._damaged(split, name, key, f"a chunk does not decode ({exc})") from exc
        bad = integrity.check_blocks(block, expected, first, per_chunk)
        if bad:
            keys = [arr.metadata.encode_chunk_key((i, *(0,) * (arr.ndim - 1))) for i in bad]
            raise self._damaged(split, name, key, f"checksum mismatch in chunk(s) {keys}: the bytes on disk changed")
        if scalar:
            local = int(rows) % length - offset
        elif isinstance(rows, slice) and (rows.step or 1) > 0:
            start, stop, step = rows.indices(length)
            local = slice(start - offset, max(stop - offset, 0), step)
        else:
            idx = np.arange(length)[rows] if isinstance(rows, slice) else np.asarray(rows)
            local = np.where(idx < 0, idx + length, idx) - offset
        out = block[local]
        if rest:
            out = out[rest] if scalar else out[(slice(None), *rest)]
        return out

    # ----------------------------------------------------------- verifying
    def verify_episode(self, name: str, split: str = EPISODES, read_data: bool = True) -> list[Damage]:
        """Everything wrong with one episode ([] when sound).

        With `read_data`, every array is decoded and checked against its checksums; without it, only the
        structure (metadata readable, every recorded array present with its checksums, every chunk file on
        disk, lengths equal to the episode's steps), which reads no chunk.
        """
        try:
            group = self.open_episode(name, split)
        except DamagedEpisodeError as exc:
            return [exc.damage]
        expected = group.attrs.get("checksums")
        if not isinstance(expected, dict) or not expected:
            return [Damage(split, name, "", "no checksums recorded (the episode's attrs were rewritten)")]
        found = []
        steps = int(group.attrs["steps"])
        try:
            on_disk = {p.name for p in (self.path / split / name).iterdir() if p.is_dir()}
            extra = sorted(on_disk - set(expected))
        except OSError:  # an unreadable folder; the loop below names what it lacks
            extra = []
        found += [Damage(split, name, k, "array has no recorded checksum (added after the episode was written)")
                  for k in extra]
        for key in expected:
            try:
                arr = self._array(group, name, key, split)
                if arr.shape[0] != steps:
                    found.append(Damage(split, name, key, f"{arr.shape[0]} steps, the episode has {steps}"))
                elif read_data:
                    self._read(group, name, key, split)
                else:
                    missing = integrity.missing_chunk_files(self.path / split / name / key, arr)
                    if missing:
                        found.append(Damage(split, name, key, f"chunk file(s) {missing} missing"))
            except DamagedEpisodeError as exc:
                found.append(exc.damage)
        return found

    def verify(self, read_data: bool = True, splits=(EPISODES, FAILURES), progress=None) -> list[Damage]:
        """`verify_episode` over every episode of `splits`; `progress(done, total)` is called per episode."""
        names = [(split, n) for split in splits for n in self.episodes(split)]
        found = []
        for i, (split, name) in enumerate(names):
            found += self.verify_episode(name, split, read_data)
            if progress:
                progress(i + 1, len(names))
        return found

    def summary(self) -> dict[str, Any]:
        """Counts from the episodes' metadata (no chunk is read); ``unreadable`` lists episodes whose
        metadata does not open."""
        ok, failed = self.episodes(EPISODES), self.episodes(FAILURES)
        steps, unreadable = 0, []
        for n in ok:
            try:
                steps += int(self.open_episode(n).attrs["steps"])
            except StoreError:
                unreadable.append(n)
        size = sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())
        return {"episodes": len(ok), "failures": len(failed), "steps": steps,
                "success_rate": len(ok) / max(len(ok) + len(failed), 1), "bytes": size,
                "in_flight": len(self.in_flight()), "quarantined": len(self.quarantined()), "unreadable": unreadable,
                "env_id": self.meta.get("env_id")}
