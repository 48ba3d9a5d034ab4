"""Geometry of node features: boxes from masks, robust 3-D centroids from depth back-projection.

Conventions are those of `sg_bench.envs.rendering`: pinhole intrinsics with pixel centres at (col + 0.5,
row + 0.5), world-from-camera extrinsics in OpenCV axes, z-depth in metres.
"""

from __future__ import annotations

import cv2
import numpy as np


def mask_window(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight pixel window ``(row0, row1, col0, col1)`` (end-exclusive) of a non-empty (H, W) mask."""
    c0, r0, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
    return r0, r0 + h, c0, c0 + w


def touches_border(mask: np.ndarray, window: tuple[int, int, int, int] | None = None) -> bool:
    """Whether a non-empty (H, W) mask reaches the image's border (an object cut by the frame's edge)."""
    r0, r1, c0, c1 = window or mask_window(mask)
    return r0 == 0 or c0 == 0 or r1 == mask.shape[0] or c1 == mask.shape[1]


def mask_bbox(mask: np.ndarray, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Normalised box ``[x_min, x_max, y_min, y_max]`` in [0, 1] of a non-empty (H, W) mask.

    The format matches the paper's root box ``[0, 1, 0, 1]`` (the whole image).
    """
    r0, r1, c0, c1 = window or mask_window(mask)
    h, w = mask.shape
    return np.array([c0 / w, c1 / w, r0 / h, r1 / h], dtype=np.float32)


CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def erode(mask: np.ndarray) -> np.ndarray:
    """4-neighbour binary erosion by one pixel (OpenCV); pixels outside the array count as background."""
    m = mask.view(np.uint8) if mask.dtype == bool else np.ascontiguousarray(mask != 0, dtype=np.uint8)
    return cv2.erode(m, CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)


CONTINUITY_PIXELS = 3.0
"""A mask-edge pixel whose depth is within this many pixel footprints (depth / focal length) of an adjacent
pixel outside the mask belongs to that outside surface (an occluder in front, or what lies behind), not to the
object: segmentation and depth can disagree by a pixel at occlusion boundaries."""


def continuous_with_outside(depth: np.ndarray, mask: np.ndarray, focal: float) -> np.ndarray:
    """Mask pixels whose depth continues smoothly into a 4-neighbour outside the mask, (H, W) bool."""
    tol = CONTINUITY_PIXELS * depth / focal
    out = np.zeros_like(mask)
    for axis, step in ((0, 1), (0, -1), (1, 1), (1, -1)):
        nb_depth = np.roll(depth, step, axis=axis)
        nb_out = ~np.roll(mask, step, axis=axis)
        edge = [slice(None)] * 2
        edge[axis] = 0 if step == 1 else -1
        nb_out[tuple(edge)] = False  # np.roll wrapped round: there is no neighbour beyond the array
        out |= mask & nb_out & (np.abs(depth - nb_depth) < tol)
    return out


def backproject_pixels(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, intrinsics: np.ndarray,
                       extrinsics: np.ndarray) -> np.ndarray:
    """World points (N, 3) float64 of pixels (rows, cols) at z-depths `z`."""
    k = np.asarray(intrinsics, dtype=np.float64)
    z = z.astype(np.float64)
    pts = np.empty((len(z), 3))
    pts[:, 0] = (cols + 0.5 - k[0, 2]) / k[0, 0] * z
    pts[:, 1] = (rows + 0.5 - k[1, 2]) / k[1, 1] * z
    pts[:, 2] = z
    t = np.asarray(extrinsics, dtype=np.float64)
    return pts @ t[:3, :3].T + t[:3, 3]


def backproject(depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """World points (N, 3) of the masked pixels; `depth`/`mask` may be a window whose top-left pixel is `offset`."""
    rows, cols = np.nonzero(mask)
    return backproject_pixels(rows + offset[0], cols + offset[1], depth[rows, cols], intrinsics, extrinsics)


def mean_point(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, intrinsics: np.ndarray,
               extrinsics: np.ndarray) -> np.ndarray:
    """The mean of `backproject_pixels`' points (3,), float64, without forming them: back-projection is affine in
    the pixel coordinates times depth, so the mean point is the back-projection of the depth-weighted mean pixel.
    Give at least one pixel."""
    z = z.astype(np.float64)
    n = len(z)
    mz = z.sum() / n
    (fx, _, cx), (_, fy, cy), _ = np.asarray(intrinsics).tolist()
    mx = (np.dot(cols, z) / n + (0.5 - cx) * mz) / fx
    my = (np.dot(rows, z) / n + (0.5 - cy) * mz) / fy
    t = np.asarray(extrinsics, dtype=np.float64)
    return t[:3, :3] @ (mx, my, mz) + t[:3, 3]


SURFACE_TO_CENTRE = 0.7
"""For a round object, the median visible-surface point lies ~0.7 radii in front of its centre along the ray."""
COMPACT_RADIUS = 0.06
"""Objects that look larger than this (m) are fixtures, often hollow or partly in view: no push."""


def robust_centroid(depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                    max_depth: float, min_pixels: int = 3, to_centre: bool = True,
                    window: tuple[int, int, int, int] | None = None) -> np.ndarray | None:
    """World-frame 3-D centroid of an object from its mask and the depth image, or None if unusable.

    Robust to mask edges (the mask is eroded by a pixel when enough pixels remain; a mask too small for that
    drops the edge pixels whose depth continues into a neighbour outside the mask, `continuous_with_outside`:
    an occluder's depth on the mask's edge row), to depth holes (pixels with no or far depth are dropped) and to
    depth outliers (e.g. background seen through a thin part: points far from the median depth are dropped); the
    centroid is the mean of the remaining points. A camera sees only an object's near side: with `to_centre` that
    surface centroid is pushed along the viewing ray by `SURFACE_TO_CENTRE` times the object's apparent radius
    (half the smaller side of its mask's box, in metres at the median depth), which brings it to the centre of a
    compact object;
    objects with an apparent radius above `COMPACT_RADIUS` keep the surface median.
    """
    r0, r1, c0, c1 = window or mask_window(mask)
    # Work in the mask's window, padded by a pixel so that erosion sees the mask's true edge.
    pr0, pc0 = max(r0 - 1, 0), max(c0 - 1, 0)
    m = mask[pr0:r1 + 1, pc0:c1 + 1]
    d = depth[pr0:r1 + 1, pc0:c1 + 1]
    good = (d > 1e-4) & (d < 0.999 * max_depth)  # NaN and infinities fail one of them
    inner = erode(m) & good
    if np.count_nonzero(inner) >= min_pixels:
        valid = inner
    else:  # too small to erode: keep the edge pixels whose depth is the object's, not a neighbour's
        clean = m & good & ~continuous_with_outside(d, m, 0.5 * float(intrinsics[0, 0] + intrinsics[1, 1]))
        valid = clean if clean.any() else m & good
    if not valid.any():
        return None
    rows, cols = np.nonzero(valid)
    zs = d[rows, cols]
    z = float(np.partition(zs, len(zs) // 2)[len(zs) // 2])
    near = np.abs(zs - z) < max(0.1, 0.5 * z * (c1 - c0 + r1 - r0) / (intrinsics[0, 0] + intrinsics[1, 1]))
    centre = mean_point(rows[near] + pr0, cols[near] + pc0, zs[near], intrinsics, extrinsics)
    if to_centre:
        radius = 0.5 * min((c1 - c0) / intrinsics[0, 0], (r1 - r0) / intrinsics[1, 1]) * z
        if radius <= COMPACT_RADIUS:
            ray = centre - np.asarray(extrinsics)[:3, 3]
            centre = centre + SURFACE_TO_CENTRE * radius * ray / max(np.linalg.norm(ray), 1e-9)
    return centre.astype(np.float32)


def _interpolation(src_side: int, dst_side: int) -> int:
    """Area averaging when shrinking (no aliasing), bilinear when enlarging."""
    return cv2.INTER_AREA if src_side >= dst_side else cv2.INTER_LINEAR


def crop_squares(bboxes: np.ndarray, h: int, w: int, pad: float = 0.1) -> np.ndarray:
    """(N, 3) int: the square crop (row0, col0, side) round each normalised box of `bboxes` (N, 4) in an image of
    (h, w), padded by `pad` (at least 4 px wide); it may leave the image (`crop_resize`)."""
    b = np.asarray(bboxes, np.float32).reshape(-1, 4)
    x0, x1, y0, y1 = b.T
    cx, cy = (x0 + x1) / 2 * w, (y0 + y1) / 2 * h
    side = np.maximum(np.ceil(np.maximum((x1 - x0) * w, (y1 - y0) * h) * (1 + pad)).astype(np.int64), 4)
    half = (side / 2).astype(np.float32)  # exact; the corners in float32, as the box
    return np.stack([np.floor(cy - half), np.floor(cx - half), side], 1).astype(np.int64)


def crop_resize(rgb: np.ndarray, bbox: np.ndarray, size: int, pad: float = 0.1,
                square: tuple[int, int, int] | None = None) -> np.ndarray:
    """Square crop (size, size, 3) uint8 around a normalised box, padded by `pad` (at least 4 px wide); image
    edges are replicated where the square leaves the image; area interpolation when shrinking. `square`: the
    box's `crop_squares` row, when already known."""
    h, w = rgb.shape[:2]
    r0, c0, side = square if square is not None else crop_squares(bbox, h, w, pad)[0].tolist()
    c1, r1 = c0 + side, r0 + side
    patch = np.ascontiguousarray(rgb[max(r0, 0):min(r1, h), max(c0, 0):min(c1, w)])  # the box is in the image
    if r0 < 0 or c0 < 0 or r1 > h or c1 > w:
        patch = cv2.copyMakeBorder(patch, max(-r0, 0), max(r1 - h, 0), max(-c0, 0), max(c1 - w, 0),
                                   cv2.BORDER_REPLICATE)
    return cv2.resize(patch, (size, size), interpolation=_interpolation(side, size))


def resize(rgb: np.ndarray, size: int) -> np.ndarray:
    """A whole image resized to (size, size, 3): area interpolation when shrinking, bilinear when enlarging."""
    h, w = rgb.shape[:2]
    return cv2.resize(np.ascontiguousarray(rgb), (size, size), interpolation=_interpolation(min(h, w), size))
