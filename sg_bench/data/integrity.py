"""End-to-end checks of stored arrays: per-chunk CRC32C of the decoded bytes, and chunk files that must exist.

Every array of an episode is chunked along time only (``chunks = (n, *shape[1:])``), so its chunks are the
blocks of rows ``[i * n, (i + 1) * n)``. When an episode is written, the CRC32C of each block's decoded bytes
(C order) is recorded in the episode's attrs (``checksums``, with ``checksum_algorithm``); a reader decodes the
whole blocks a read touches and compares. This catches what the codec cannot:

- a missing chunk file, which zarr reads back as the fill value with no error (chunks are written even when
  they hold only the fill value, so every chunk of the grid must exist on disk);
- bytes changed on disk that still decode (zstd's own frame checksum is on for new stores as well, which
  turns most of those into a decode error first);
- an array swapped, truncated or rewritten by something other than the collector.

The helpers here know nothing of stores; `EpisodeStore` calls them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import google_crc32c
import numpy as np

ALGORITHM = "crc32c"


@dataclass(frozen=True)
class Damage:
    """One problem found in a stored episode: which split, episode, array (``""`` for the episode as a whole)
    and what is wrong."""

    split: str
    episode: str
    array: str
    reason: str

    def __str__(self) -> str:
        where = f"{self.split}/{self.episode}" + (f"/{self.array}" if self.array else "")
        return f"{where}: {self.reason}"


def crc32c(data: bytes) -> int:
    """CRC32C of `data` (the store's checksum for metadata files and records)."""
    return google_crc32c.value(data)


def block_checksums(value: np.ndarray, rows_per_chunk: int) -> list[int]:
    """CRC32C of each block of `rows_per_chunk` rows of `value` (the last block may be shorter)."""
    value = np.ascontiguousarray(value)
    n = len(value)
    if n == 0:
        return []
    return [google_crc32c.value(memoryview(value[i:i + rows_per_chunk]).cast("B"))
            for i in range(0, n, rows_per_chunk)]


def chunk_range(length: int, rows_per_chunk: int, rows: np.ndarray | slice) -> tuple[int, int]:
    """The chunk indices ``[first, last)`` that cover `rows` (a slice or an index array along time)."""
    if isinstance(rows, slice):
        idx = np.arange(length)[rows]
    else:
        idx = np.asarray(rows).reshape(-1)
        idx = np.where(idx < 0, idx + length, idx)
    if idx.size == 0:
        return 0, 0
    if idx.min() < 0 or idx.max() >= length:
        raise IndexError(f"rows {int(idx.min())}..{int(idx.max())} outside an array of {length} steps")
    return int(idx.min()) // rows_per_chunk, int(idx.max()) // rows_per_chunk + 1


def missing_chunk_files(array_dir: Path, arr, first: int = 0, last: int | None = None) -> list[str]:
    """Chunk keys among time chunks ``[first, last)`` of zarr array `arr` with no file under `array_dir`."""
    grid = arr.cdata_shape
    last = grid[0] if last is None else last
    missing = []
    for i in range(first, last):
        for rest in np.ndindex(*grid[1:]):
            key = arr.metadata.encode_chunk_key((i, *rest))
            if not (array_dir / key).is_file():
                missing.append(key)
    return missing


def check_blocks(block: np.ndarray, expected: list[int], first: int, rows_per_chunk: int) -> list[int]:
    """Indices of the chunks in `block` (which starts at chunk `first`) whose CRC32C differs from `expected`."""
    got = block_checksums(block, rows_per_chunk)
    return [first + j for j, crc in enumerate(got) if first + j >= len(expected) or crc != expected[first + j]]
