"""The errors the data layer raises on purpose (the CLI reports them without a traceback)."""

from __future__ import annotations

from sg_bench.data.integrity import Damage
from sg_bench.errors import SgBenchError


class StoreError(SgBenchError, RuntimeError):
    """A store that cannot be used as asked: corrupt, half-written, locked, from another env version, or mismatched."""


class DamagedEpisodeError(StoreError):
    """An episode whose stored data does not match what was written; `damage` says which episode and array."""

    def __init__(self, damage: Damage, fix: str):
        super().__init__(f"{damage}; {fix}")
        self.damage = damage
