"""What the agents' tests share: one small demo store."""

from __future__ import annotations

import pytest

ENV = "sg_bench/PineappleBowl-v0"


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    """Three PineappleBowl expert demos at 32x32 (cameras, so every method can train from it)."""
    from sg_bench.data.collect import collect  # renders: imported when a test asks, after its module's imports

    path = tmp_path_factory.mktemp("agents") / "pineapple"
    collect(ENV, 3, path, workers=1, image_size=32, progress=False)
    return path
