"""A node's centre fused over every view it was seen in (`SceneGraphConfig.centroid="fused"`).

One frame shows only the near side of an object, and of a large one often only a part: the centroid of that
frame's surface points is off the object's centre by up to half its size. `FusedCentre` keeps, per node, the
world-frame surface points of every view in a voxel grid (the mean point of each occupied voxel) and reports the
centre of their bounding box, which approaches the object's centre as more of it comes into view and stays put
while it is out of view. Nothing is pushed along the viewing ray, so a flat object stays on its surface.

Points come from the eroded mask only (`interior_points`): a mask's edge pixels can hold the depth of what lies
beside or behind the object, and one such point would stretch the box for good.

An object that moves (carried, pushed, dropped) makes the old points wrong. Each view is checked against the last
one (`MotionCheck`), both ways, by free space: a point of the new view where the old camera saw past it (its depth
at that pixel lies behind the point), or a fused point where the new camera sees past it, cannot belong to a
static object. When more than `MOVED_SHARE` of the points that either view can judge say so, or the new points lie
`APART_M` away from every fused one, the node forgets its points and starts again from the new view. Points on the
rim of the other view's mask (`RIM_PX`) are not judged: a pixel's worth of misalignment there is not motion.

Memory per node is bounded: at most `MAX_VOXELS` voxels (past it the voxel size doubles and voxels merge), the
last view's depth and mask, and at most `MAX_POINTS` points taken from a view (a regular subsample of the mask).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sg_bench.wrappers.perception.geometry import CONTINUITY_PIXELS, erode

VOXEL_M = 0.015
"""Side of a fused voxel (m) until the node outgrows `MAX_VOXELS`."""
MAX_VOXELS = 2048
"""Voxels a node keeps at most; one more and the voxel side doubles (the voxels merge)."""
MAX_POINTS = 384
"""Points a view adds at most: a mask with more interior pixels is subsampled on a regular pixel grid."""
MIN_POINTS = 3
"""A view with fewer interior points (a sliver, a thin part) adds nothing."""
MOVED_SHARE = 0.4
"""Share of the judged points contradicting free space above which the object has moved."""
MIN_JUDGED = 8
"""Fewer judged points than this decide nothing (the views barely overlap)."""
FREE_TOL_M = 0.005
"""Depth tolerance of the free-space test (m), plus one pixel's footprint at the point's depth."""
RIM_PX = 2
"""Pixels of the other view's mask rim that are not judged."""
APART_M = 0.05
"""A view whose points all lie this far outside the fused points' box is the object somewhere else."""
BAND = 0.5
_OFFSET = 1 << 20
_BITS = 21


@dataclass
class View:
    """What the motion check needs of one view of a node: the frame's depth, camera, and the node's mask."""

    depth: np.ndarray
    """(H, W) z-depth (m); pixels at or past `max_depth` saw nothing."""
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    labels: np.ndarray
    """2 on the node's mask, 1 on its rim (`RIM_PX` around it), 0 elsewhere, over ``window``."""
    window: tuple[int, int]
    """Top-left pixel (row, col) of `labels` in the frame."""

    @classmethod
    def of(cls, depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
           window: tuple[int, int, int, int]) -> "View":
        h, w = mask.shape
        r0, r1, c0, c1 = window
        r0, c0, r1, c1 = max(r0 - RIM_PX, 0), max(c0 - RIM_PX, 0), min(r1 + RIM_PX, h), min(c1 + RIM_PX, w)
        m = mask[r0:r1, c0:c1].view(np.uint8)
        rim = cv2.dilate(m, np.ones((2 * RIM_PX + 1,) * 2, np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return cls(depth, np.asarray(intrinsics, np.float64), np.asarray(extrinsics, np.float64), rim + m, (r0, c0))

    def judge(self, points: np.ndarray, slack: float = 0.0) -> tuple[int, int]:
        """(contradicting, judged) among world `points`: a point contradicts this view where the view saw past it
        (off the mask's rim); it agrees where it lies on the mask's surface; the rest (off the image, hidden
        behind something nearer, on the rim) is not judged."""
        t = self.extrinsics
        cam = (points - t[:3, 3]) @ t[:3, :3]
        z = cam[:, 2]
        k = self.intrinsics
        h, w = self.depth.shape
        front = z > 1e-3
        z = np.where(front, z, 1.0)
        col = np.floor(k[0, 0] * cam[:, 0] / z + k[0, 2])
        row = np.floor(k[1, 1] * cam[:, 1] / z + k[1, 2])
        inside = front & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        row, col, z = row[inside].astype(np.intp), col[inside].astype(np.intp), z[inside]
        seen = self.depth[row, col]
        lr, lc = row - self.window[0], col - self.window[1]
        lh, lw = self.labels.shape
        in_win = (lr >= 0) & (lr < lh) & (lc >= 0) & (lc < lw)
        label = np.zeros(len(z), np.uint8)
        label[in_win] = self.labels[lr[in_win], lc[in_win]]
        tol = FREE_TOL_M + slack + z / k[0, 0]
        past = (seen > z + tol) & (label != 1)
        agree = (label == 2) & (np.abs(seen - z) <= tol)
        n_past = int(past.sum())
        return n_past, n_past + int(agree.sum())


def interior_points(depth: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                    max_depth: float, window: tuple[int, int, int, int], max_points: int = MAX_POINTS) -> np.ndarray:
    """World points (N, 3) float64 of the mask's interior (eroded by a pixel) with a trusted depth, at most
    `max_points` of them (every s-th row and column of the window, s as small as that allows).

    A depth is trusted when it is valid, within the object's apparent size of the interior's median depth (the
    band `robust_centroid` keeps) and continuous with one of its four neighbours (within `CONTINUITY_PIXELS`
    footprints): segmentation and depth are separate passes and disagree on a stray pixel now and then."""
    r0, r1, c0, c1 = window
    pr0, pc0 = max(r0 - 1, 0), max(c0 - 1, 0)
    m = erode(mask[pr0:r1 + 1, pc0:c1 + 1])
    d = depth[pr0:r1 + 1, pc0:c1 + 1].astype(np.float64)
    m &= (d > 1e-4) & (d < 0.999 * max_depth)  # NaN fails both
    if not m.any():
        return np.zeros((0, 3))
    k = np.asarray(intrinsics, dtype=np.float64)
    zs = d[m]
    z_med = float(np.partition(zs, len(zs) // 2)[len(zs) // 2])
    band = max(0.1, BAND * z_med * (c1 - c0 + r1 - r0) / (k[0, 0] + k[1, 1]))
    m &= np.abs(d - z_med) < band
    tol = CONTINUITY_PIXELS * d / k[0, 0]
    pad = np.pad(d, 1, constant_values=np.inf)
    linked = ((np.abs(pad[:-2, 1:-1] - d) < tol) | (np.abs(pad[2:, 1:-1] - d) < tol)
              | (np.abs(pad[1:-1, :-2] - d) < tol) | (np.abs(pad[1:-1, 2:] - d) < tol))
    m &= linked
    rows, cols = np.nonzero(m)
    n = len(rows)
    if n > max_points:  # the same regular grid every view: every s-th row and column of the frame
        s = int(np.ceil(np.sqrt(n / max_points)))
        keep = ((rows + pr0) % s == 0) & ((cols + pc0) % s == 0)
        while keep.sum() > max_points:
            s += 1
            keep = ((rows + pr0) % s == 0) & ((cols + pc0) % s == 0)
        rows, cols = rows[keep], cols[keep]
    z = d[rows, cols]
    rows, cols = rows + pr0, cols + pc0
    pts = np.empty((len(z), 3))
    pts[:, 0] = (cols + 0.5 - k[0, 2]) / k[0, 0] * z
    pts[:, 1] = (rows + 0.5 - k[1, 2]) / k[1, 1] * z
    pts[:, 2] = z
    t = np.asarray(extrinsics, dtype=np.float64)
    return pts @ t[:3, :3].T + t[:3, 3]


def _keys(points: np.ndarray, voxel: float) -> np.ndarray:
    idx = np.clip(np.floor(points / voxel).astype(np.int64) + _OFFSET, 0, (1 << _BITS) - 1)
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


class FusedCentre:
    """One node's fused surface points: voxel keys, the sum and count of the points in each voxel, the last view.

    `update` adds a view (after the motion check); `centre` is the middle of the voxel means' bounding box.
    """

    def __init__(self, voxel: float = VOXEL_M, max_voxels: int = MAX_VOXELS):
        self.base_voxel, self.max_voxels = voxel, max_voxels
        self.clear()
        self.restarts = 0
        """Times the node forgot its points because the object moved."""

    def clear(self) -> None:
        """Forget every point (the object moved)."""
        self.voxel = self.base_voxel
        self.keys = np.zeros(0, np.int64)
        self.sums = np.zeros((0, 3))
        self.counts = np.zeros(0)
        self.last_view: View | None = None
        self.lo = self.hi = None

    @property
    def voxel_count(self) -> int:
        return len(self.keys)

    @property
    def centre(self) -> np.ndarray | None:
        """World-frame centre of the fused points' bounding box, or None before any point."""
        return None if self.lo is None else (self.lo + self.hi) / 2

    def moved(self, points: np.ndarray, view: View) -> bool:
        """Whether `points` (seen in `view`) say the object has left the place of the fused points."""
        if self.lo is None:
            return False
        if np.any(points.max(axis=0) < self.lo - APART_M) or np.any(points.min(axis=0) > self.hi + APART_M):
            return True
        means = self.sums / self.counts[:, None]
        stride = max(len(means) // MAX_POINTS, 1)  # the fused points, thinned to a view's worth
        past_new, judged_new = self.last_view.judge(points)
        past_old, judged_old = view.judge(means[::stride], slack=0.5 * self.voxel)
        judged = judged_new + judged_old
        return judged >= MIN_JUDGED and past_new + past_old > MOVED_SHARE * judged

    def update(self, points: np.ndarray, view: View) -> None:
        """Add a view's interior points (N, 3), after forgetting the old ones if the object has moved."""
        if len(points) < MIN_POINTS:
            return
        if self.moved(points, view):
            self.clear()
            self.restarts += 1
        keys = np.concatenate([self.keys, _keys(points, self.voxel)])
        sums = np.concatenate([self.sums, points])
        counts = np.concatenate([self.counts, np.ones(len(points))])
        self._merge(keys, sums, counts)
        while len(self.keys) > self.max_voxels:
            self.voxel *= 2
            self._merge(_keys(self.sums / self.counts[:, None], self.voxel), self.sums, self.counts)
        means = self.sums / self.counts[:, None]
        self.lo, self.hi = means.min(axis=0), means.max(axis=0)
        self.last_view = view

    def _merge(self, keys: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> None:
        self.keys, inv = np.unique(keys, return_inverse=True)
        n = len(self.keys)
        self.counts = np.bincount(inv, weights=counts, minlength=n)
        self.sums = np.stack([np.bincount(inv, weights=sums[:, j], minlength=n) for j in range(3)], axis=1)
