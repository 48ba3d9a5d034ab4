"""`CameraFrame`: one camera's view, the input of every perception step (online from an adapter, offline from a
stored episode). Plain numpy, no gymnasium."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class CameraFrame:
    """One camera's view. Shapes: rgb (H, W, 3) uint8, depth (H, W) float32 m, segmentation (H, W) int32;
    intrinsics (3, 3) pinhole, pixel centres at (col + 0.5, row + 0.5); extrinsics (4, 4) world-from-camera in
    OpenCV axes; depth is z-depth, `max_depth` the far plane (pixels at it hold no surface)."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    max_depth: float
    segmentation: np.ndarray | None = None
    """Instance ids (0 = background), when the source has them (simulators)."""
    instance_names: dict[int, str] = field(default_factory=dict)
