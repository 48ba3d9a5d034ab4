"""Geometry of node features: boxes from masks, robust 3-D centroids from depth back-projection.

Conventions are those of `sg_bench.envs.rendering`: pinhole intrinsics with pixel centres at (col + 0.5,
row + 0.5), world-from-camera extrinsics in OpenCV axes, z-depth in metres.
"""

from __future__ import annotations

import numpy as np


def mask_bbox(mask: np.ndarray) -> np.ndarray:
    """Normalised box ``[x_min, x_max, y_min, y_max]`` in [0, 1] of a non-empty (H, W) mask.

    The format matches the paper's root box ``[0, 1, 0, 1]`` (the whole image).
    """
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return np.array([cols[0] / w, (cols[-1] + 1) / w, rows[0] / h, (rows[-1] + 1) / h], dtype=np.float32)


def erode(mask: np.ndarray) -> np.ndarray:
    """4-neighbour binary erosion by one pixel (mask edges mix foreground and background depth)."""
    out = mask.copy()
    out[1:] &= mask[:-1]
    out[:-1] &= mask[1:]
    out[:, 1:] &= mask[:, :-1]
    out[:, :-1] &= mask[:, 1:]
    out[0, :] = out[-1, :] = out[:, 0] = out[:, -1] = False
    return out


def backproject(depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the masked pixels."""
    rows, cols = np.nonzero(mask)
    z = depth[rows, cols].astype(np.float64)
    k = np.asarray(intrinsics, dtype=np.float64)
    x = (cols + 0.5 - k[0, 2]) / k[0, 0] * z
    y = (rows + 0.5 - k[1, 2]) / k[1, 1] * z
    pts = np.stack([x, y, z], axis=1)
    t = np.asarray(extrinsics, dtype=np.float64)
    return pts @ t[:3, :3].T + t[:3, 3]


SURFACE_TO_CENTRE = 0.7
"""For a round object, the median visible-surface point lies ~0.7 radii in front of its centre along the ray."""
COMPACT_RADIUS = 0.06
"""Objects that look larger than this (m) are fixtures, often hollow or partly in view: no push."""


def robust_centroid(depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                    max_depth: float, min_pixels: int = 3, to_centre: bool = True) -> np.ndarray | None:
    """World-frame 3-D centroid of an object from its mask and the depth image, or None if unusable.

    Robust to mask edges (the mask is eroded by a pixel when enough pixels remain) and to depth holes (pixels
    with no or far depth are dropped); the per-axis median rejects the remaining outliers (e.g. background
    seen through a thin part). A camera sees only an object's near side: with `to_centre` the surface median is
    pushed along the viewing ray by `SURFACE_TO_CENTRE` times the object's apparent radius (half the smaller
    side of its mask's box, in metres at the median depth), which brings it to the centre of a compact object;
    objects with an apparent radius above `COMPACT_RADIUS` keep the surface median.
    """
    inner = erode(mask)
    use = inner if inner.sum() >= min_pixels else mask
    valid = use & np.isfinite(depth) & (depth > 1e-4) & (depth < 0.999 * max_depth)
    if valid.sum() < 1:
        return None
    points = backproject(depth, valid, intrinsics, extrinsics)
    centre = np.median(points, axis=0)
    if to_centre:
        rows, cols = np.nonzero(mask)
        z = float(np.median(depth[valid]))
        radius = 0.5 * min((cols.max() - cols.min() + 1) / intrinsics[0, 0], (rows.max() - rows.min() + 1) / intrinsics[1, 1]) * z
        if radius <= COMPACT_RADIUS:
            ray = centre - np.asarray(extrinsics)[:3, 3]
            centre = centre + SURFACE_TO_CENTRE * radius * ray / max(np.linalg.norm(ray), 1e-9)
    return centre.astype(np.float32)


def crop_resize(rgb: np.ndarray, bbox: np.ndarray, size: int, pad: float = 0.1) -> np.ndarray:
    """Square crop (size, size, 3) uint8 around a normalised box, padded by `pad`, nearest-neighbour resized."""
    h, w = rgb.shape[:2]
    x0, x1, y0, y1 = bbox
    cx, cy = (x0 + x1) / 2 * w, (y0 + y1) / 2 * h
    half = max((x1 - x0) * w, (y1 - y0) * h) * (1 + pad) / 2
    half = max(half, 2.0)
    xs = np.clip(np.floor(cx - half + (np.arange(size) + 0.5) * (2 * half / size)).astype(int), 0, w - 1)
    ys = np.clip(np.floor(cy - half + (np.arange(size) + 0.5) * (2 * half / size)).astype(int), 0, h - 1)
    return rgb[ys[:, None], xs[None, :]]


def resize(rgb: np.ndarray, size: int) -> np.ndarray:
    """Nearest-neighbour resize of a whole image to (size, size, 3)."""
    h, w = rgb.shape[:2]
    ys = np.minimum((np.arange(size) + 0.5) * h / size, h - 1).astype(int)
    xs = np.minimum((np.arange(size) + 0.5) * w / size, w - 1).astype(int)
    return rgb[ys[:, None], xs[None, :]]
