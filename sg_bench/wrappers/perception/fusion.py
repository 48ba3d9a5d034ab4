"""Node centres fused over every view a node was seen in (`SceneGraphConfig.centroid="fused"`).

One frame shows only the near side of an object, and of a large one often only a part: the centroid of that
frame's surface points is off the object's centre by up to half its size. `FusedCentres` keeps, per node, the box
of the world-frame surface points of every view so far and reports its centre, which approaches the object's
centre as more of it comes into view and stays put while it is out of view. Nothing is pushed along the viewing
ray, so a flat object stays on its surface. A compact object (a cup, a toy) seen from one side is completed: it is
taken to be as deep as it is wide in plan, so its centre lies behind the middle of the surface seen
(`FusedCentres.centres`). What no view shows of a large object (the top of a shelf above the frame) stays
unknown, unless the object's size is known (`SceneGraphConfig.sizes`, `FusedCentres.sizes`): its box is then
completed to that size on the sides no view has bounded (`FusedCentres.completed`).

Points come from a mask's interior only (`interior_points`): a mask's edge pixels can hold the depth of what lies
beside or behind the object, and one such point would stretch the box for good.

An object that moves (carried, pushed, dropped) makes the old points wrong. Each view of a node is checked against
what the node holds, both ways, by free space (`judge`): a new point where the node's last view saw past it (the old
depth at that pixel lies behind the point), or an old point where the new view sees past it, cannot belong to a
static object. When more than `MOVED_SHARE` of the points that the views can judge say so, or the new points all lie
far outside the node's box (`FusedCentres.margin`), the node's object has moved. A small move in view (a door
swung by the arm, a carried toy) is tracked when it can be: the node's voxels are registered rigidly onto the new
view's points (`register`: trimmed point-to-point ICP from where they were, as object-level fusion tracks each
object's pose), and the move is kept when most of the view's points then lie on the moved voxels and the new view no
longer sees through them (`FusedCentres.tracks`). The node then keeps everything seen of it, moved with it. A jump
(the points far outside the box) or a move that no rigid motion explains makes the node forget its points and
start again from the new view.
Both checks read the whole frame (`FrameView`): an old point that now projects beside the node's mask, where the
view sees past it, is as much evidence as one on it (a panel swung about one end, seen again only near that
end). A view too thin to add points (a door seen edge-on) is still checked against the old points. Not judged,
since a pixel's misalignment there is not motion: points within `RIM_PX` of any mask's edge of the other view, on
two of its masks, or near a depth edge of it (`depth_edges`: a thin wall seen edge-on, the rim of an opening), and
points on the node's own mask where a pixel is wider than `COARSE_VOXELS` voxels (a far oven's few pixels each span
its opening). A view cut by the frame's edge of a fixture-sized node (`LARGE_M`) can show any part of it, so its
place far from the box is no evidence either. The old points are the node's voxels (`VOXEL_M`: the first point of
every voxel occupied since the last start), so a drift too slow to see from one frame to the next still shows once
it exceeds the tolerance.

Memory per node is bounded: its box, at most `MAX_VOXELS` voxels (past that its voxel side doubles and its voxels
merge), the sum of its views' horizontal directions and its last view, a `FrameView` that every node seen in that
frame shares (8 bytes a pixel), so at most one frame per node and the current one are held. A view adds at most
`MAX_POINTS` points (a regular subsample of the mask). Every node seen in a frame is updated in one vectorised pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from sg_bench.wrappers.perception.geometry import CROSS, backproject_pixels, touches_border

VERSION = 5
"""Bump when what the estimator reports changes: the offline graphs of ``centroid="fused"`` key it."""
VOXEL_M = 0.015
"""Side of a node's voxels (m) until the node outgrows `MAX_VOXELS`."""
MAX_VOXELS = 2048
"""Voxels a node keeps at most; past that its voxel side doubles (its voxels merge)."""
MAX_POINTS = 384
"""Points a view adds at most per node: a regular subsample of the mask's interior."""
JUDGED_POINTS = 64
"""Points of each side (the view's, the node's voxels) the motion check projects at most per node, evenly spread."""
MIN_POINTS = 3
"""A view with fewer interior points (a sliver, a thin part, a far object) adds nothing."""
DEPTH_BAND = 1.0
"""A view's points lie within this many apparent sizes of the object (at least 0.1 m) of its median depth: a
stray pixel where segmentation and depth (separate render passes) disagree holds the depth of something else."""
COARSE_VOXELS = 2.0
"""A pixel wider than this many of a node's voxels at a point's depth does not judge the point on the node's own
mask (`judge`)."""
MOVED_SHARE = 0.2
"""Share of the judged points contradicting free space above which the object has moved."""
MIN_JUDGED = 8
"""Fewer judged points than this decide nothing (the two views barely overlap)."""
FREE_TOL_M = 0.005
"""Depth tolerance of the free-space test (m), plus one pixel's footprint at the point's depth."""
RIM_PX = 2
"""Pixels round a view's mask, and round its depth edges, whose points are not judged."""
EDGE_SLOPE = 2.0
"""Depth change per lateral metre (a surface at 63 degrees to the view) above which a view's depth has an edge."""
APART_M = 0.05
"""A view whose points all lie further outside a node's box than this, and than the box's longest side, shows the
object somewhere else."""
COMPACT_M = 0.12
"""A node whose box is at most this long is compact (a cup, a toy, a small box): `FusedCentres.centres` completes
its unseen back."""
FLAT_SHARE = 0.25
"""A box whose height is under this share of its plan's longest side is flat: no completion."""
LARGE_M = 0.2
"""A node whose box is longer than this is a fixture's size (a cabinet, an oven, a shelf): a view of it cut by the
frame's edge can show any part of it, far outside the part seen so far, so such a view's place is no evidence of
motion (free space still is). Objects that are carried are smaller."""
TRACK_POINTS = 128
"""Points of a view that a registration (`register`) matches at most, evenly spread (against all the voxels)."""
TRACK_ITERS = 40
"""ICP iterations at most of a registration."""
TRACK_REACH_M = 0.05
"""Farthest match of a registration's first iteration (m): a move in view between two frames is smaller; the reach
shrinks by `TRACK_SHRINK` an iteration to the tolerance."""
TRACK_SHRINK = 0.6
TRACK_STILL_M = 5e-5
"""A registration stops once an iteration moves no point by more than this (m)."""
TRACK_TOL_M = 0.01
"""A view's point lies on the moved voxels within this (m), plus half a voxel."""
TRACK_SHARE = 0.5
"""Share of a view's points that must lie on the moved voxels for a registration to be kept."""
BESIDE_PX = RIM_PX + 2
"""A view bounds a side of a node's box only with points farther than this from the frame's edge and from every
nearer mask (`beside`, `FusedCentres.bound`): nearer, the object may go on out of the frame or behind the other."""
EDGE_PX = 1.5
"""How far inside a mask's edge its interior points end (pixels): its edge pixels are dropped, and a pixel's point
lies at its middle. A known size's remainder gives a bound side up to this much (`FusedCentres.completed`)."""
OCCLUDER_M = 0.02
"""Another mask counts as in front of a pixel (`beside`) where it is this much nearer to the camera (m)."""
LOOK_SHARE = 0.5
"""A known size's remainder along a horizontal axis whose two sides the views bounded goes to the side facing
away from the views (the object's own hidden back) when their mean direction lies this much along that axis."""
_AXIS_BITS = 18
"""Bits of each voxel index in a key (the node's index above them): +-2**17 voxels from the origin."""
_NODE_SHIFT = 3 * _AXIS_BITS
_RIM_KERNEL = np.ones((2 * RIM_PX + 1,) * 2, np.uint8)


@dataclass
class FrameView:
    """One frame as the free-space test reads it, shared by every node seen in it: its depth, which node's mask
    each pixel lies on, where a pixel's misalignment crosses from one surface to another, and the camera."""

    depth: np.ndarray
    """(H, W) z-depth (m), float32; pixels at the far plane saw nothing."""
    label: np.ndarray
    """(H, W) uint16: 1 + the index of the node whose mask holds the pixel (the last of them where masks overlap);
    0 on none."""
    rim: np.ndarray
    """(H, W) bool: within `RIM_PX` of a mask's edge (either side), or on two masks."""
    edge: np.ndarray
    """(H, W) bool: the frame's `depth_edges`."""
    extrinsics: np.ndarray
    """(4, 4) world-from-camera, float64."""
    params: tuple[float, ...]
    """fx, fy, cx, cy of the camera."""
    overlap: bool = False
    """Whether two masks share a pixel (`label` then holds one of them there)."""

    def interior_points(self, seen: list[tuple[int, np.ndarray, tuple[int, int, int, int]]], max_depth: float,
                        per_px: float) -> tuple[np.ndarray, ...]:
        """`interior_points` of every mask of `seen` (the frame's, in increasing node index) at once: the trusted
        points' frame (rows, cols), depths and positions in `seen` (grouped by position, each group in the order
        `interior_points` gives), and each view's count of them. `per_px`: metres per metre of depth of a pixel's
        side (``1 / (fx + fy)``). Where masks overlap they are taken one by one, so that a pixel of two masks
        counts for both."""
        if self.overlap:
            return _interior_points_each(self.depth, seen, max_depth, per_px)
        label, n = self.label, len(seen)
        # a pixel is interior where it and its four neighbours lie on one mask (outside the frame: on none)
        inner = label > 0
        inner[1:] &= label[1:] == label[:-1]
        inner[:-1] &= label[:-1] == label[1:]
        inner[:, 1:] &= label[:, 1:] == label[:, :-1]
        inner[:, :-1] &= label[:, :-1] == label[:, 1:]
        inner[0] = inner[-1] = inner[:, 0] = inner[:, -1] = False
        inner &= (self.depth > 1e-4) & (self.depth < 0.999 * max_depth)  # a valid depth (NaN fails both)
        flat = np.flatnonzero(inner)
        node = label.ravel()[flat]
        flat = flat[np.argsort(node, kind="stable")]
        rows, cols = np.divmod(flat, label.shape[1])
        position = np.zeros(max(i for i, _, _ in seen) + 2, np.intp)  # a label's position in `seen`
        position[[i + 1 for i, _, _ in seen]] = np.arange(n)
        owner = position[label.ravel()[flat]]
        z = self.depth.ravel()[flat]
        n_valid = np.bincount(owner, minlength=n)
        ok = n_valid >= MIN_POINTS
        median = np.zeros(n)
        if ok.any():  # each group's middle depth: its place in the order of (group, depth) (0 <= z / max_depth < 1)
            middle = (np.cumsum(n_valid) - n_valid + n_valid // 2)[ok]
            median[ok] = z[np.argpartition(owner + z / max_depth, middle)[middle]]
        windows = np.array([window for _, _, window in seen], np.float64)
        apparent = (windows[:, 1] - windows[:, 0] + windows[:, 3] - windows[:, 2]) * per_px
        band = np.maximum(0.1, DEPTH_BAND * apparent * median)
        good = ok[owner] & (np.abs(z - median[owner]) < band[owner])
        for k in np.flatnonzero(n_valid > MAX_POINTS):  # a large view: a regular subsample of its points
            run = np.flatnonzero(owner == k)
            s, keep = int(np.sqrt(n_valid[k] / MAX_POINTS)), good[run]
            while np.count_nonzero(keep) > MAX_POINTS:
                s += 1
                keep = good[run] & (rows[run] % s == 0) & (cols[run] % s == 0)
            good[run] = keep
        owner = owner[good]
        return rows[good], cols[good], z[good], owner, np.bincount(owner, minlength=n)

    @classmethod
    def of(cls, depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
           seen: list[tuple[int, np.ndarray, tuple[int, int, int, int]]]) -> FrameView:
        """The frame of `depth` with the masks of `seen` ((node index, mask, window) each)."""
        h, w = depth.shape
        label = np.zeros((h, w), np.uint16)
        area = 0
        for i, mask, (r0, r1, c0, c1) in seen:
            m = mask[r0:r1, c0:c1]
            np.copyto(label[r0:r1, c0:c1], i + 1, where=m)
            area += np.count_nonzero(m)
        rim = cv2.dilate(label, _RIM_KERNEL) != cv2.erode(label, _RIM_KERNEL)
        overlap = area > np.count_nonzero(label)
        if overlap:  # the pixels of two masks
            count = np.zeros((h, w), np.uint8)
            for _, mask, (r0, r1, c0, c1) in seen:
                count[r0:r1, c0:c1] += mask[r0:r1, c0:c1]
            rim |= count > 1
        k = intrinsics
        return cls(np.array(depth, np.float32), label, rim, depth_edges(depth, intrinsics), extrinsics,
                   (k[0, 0], k[1, 1], k[0, 2], k[1, 2]), bool(overlap))


def beside(view: FrameView) -> np.ndarray:
    """(H, W) bool: the pixels of `view` within `BESIDE_PX` of the frame's edge, or of where their mask meets
    another one nearer to the camera by `OCCLUDER_M`: where what the view shows of an object may go on out of the
    frame or behind another object. A mask that meets a farther one (a toy before a shelf) ends where its object
    does. Only the nodes' masks are known occluders: what the detector does not name (the robot's own arm) is
    not."""
    label, depth = view.label, view.depth
    on, lifted = label > 0, depth + OCCLUDER_M
    hidden = np.zeros_like(label)  # a mask's pixels next to a nearer mask's, holding its label
    for first, second in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                          ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        la, lb = label[first], label[second]
        meet = (la != lb) & on[first] & on[second]
        np.copyto(hidden[first], la, where=meet & (depth[first] > lifted[second]))
        np.copyto(hidden[second], lb, where=meet & (depth[second] > lifted[first]))
    out = (cv2.dilate(hidden, np.ones((2 * BESIDE_PX + 1,) * 2, np.uint8)) == label) & on
    out[:BESIDE_PX] = out[-BESIDE_PX:] = True
    out[:, :BESIDE_PX] = out[:, -BESIDE_PX:] = True
    return out


def depth_edges(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels within `RIM_PX` of a depth edge of the frame (a thin wall seen edge-on, the rim of
    an opening), where the depth within `RIM_PX` spans more than a surface at `EDGE_SLOPE` would. A pixel's
    misalignment there crosses from one surface to another, so the free-space test treats them as a rim."""
    d = np.asarray(depth, np.float32)
    span = (cv2.dilate(d, _RIM_KERNEL, borderType=cv2.BORDER_REPLICATE)
            - cv2.erode(d, _RIM_KERNEL, borderType=cv2.BORDER_REPLICATE))
    return span > FREE_TOL_M + EDGE_SLOPE * 2 * RIM_PX * d / float(intrinsics[0, 0])


def judge(views: list[FrameView], frame: np.ndarray, node: np.ndarray, points: np.ndarray,
          slack: np.ndarray | float = 0.0, coarse_m: np.ndarray | float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Per world point of `points` (N, 3) of node ``node[i]``, against the view ``views[frame[i]]``: (past, agree).

    A point is past where the view saw beyond it (the view's depth there lies behind it by more than the
    tolerance) off the view's rims and depth edges: free space then, so not a static object's surface now. It
    agrees where it lies on the node's mask in that view at the view's depth. Anything else (out of the frame,
    behind the camera, hidden behind something nearer, on a rim) is neither; so is a point on the node's own mask
    where a pixel is wider than `coarse_m` at its depth (such a pixel can span an opening of the object, seen
    farther than its rim)."""
    past, agree = np.zeros(len(points), bool), np.zeros(len(points), bool)
    slack = np.full(len(points), slack) if np.ndim(slack) == 0 else slack
    coarse_m = np.full(len(points), coarse_m) if np.ndim(coarse_m) == 0 else coarse_m
    grouped = len(frame) < 2 or bool(np.all(frame[1:] >= frame[:-1]))  # each view's points one run: slices
    ends = np.searchsorted(frame, np.arange(len(views) + 1)) if grouped else None
    for g, v in enumerate(views):
        pick = slice(ends[g], ends[g + 1]) if grouped else np.flatnonzero(frame == g)
        mine = points[pick]
        if not len(mine):
            continue
        t = v.extrinsics
        cam = (mine - t[:3, 3]) @ t[:3, :3]
        fx, fy, cx, cy = v.params
        h, w = v.depth.shape
        z = cam[:, 2]
        front = z > 1e-3
        z = np.where(front, z, 1.0)
        col = np.floor(fx * cam[:, 0] / z + cx)
        row = np.floor(fy * cam[:, 1] / z + cy)
        inside = front & (np.minimum(row, col) >= 0) & (row < h) & (col < w)
        flat = np.where(inside, row * w + col, 0).astype(np.intp)
        seen = v.depth.ravel()[flat]
        own = inside & (v.label.ravel()[flat] == node[pick] + 1)
        pixel = z / fx
        edge = v.edge.ravel()[flat]
        on_own = own & ~edge & (pixel <= coarse_m[pick])
        judged_off = ~(own | edge | v.rim.ravel()[flat])  # off the node's mask, clear of rims and depth edges
        tol = FREE_TOL_M + slack[pick] + pixel
        past[pick] = inside & (seen > z + tol) & (on_own | judged_off)
        agree[pick] = on_own & (np.abs(seen - z) <= tol)
    return past, agree


def interior_points(depth: np.ndarray, mask: np.ndarray, max_depth: float, window: tuple[int, int, int, int],
                    apparent: float, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """The mask's interior (eroded by a pixel, `geometry.erode`) in the window padded by a pixel: (rows, cols)
    there, their depths, and which of them to use: those with a trusted depth (valid, and within `DEPTH_BAND`
    apparent sizes, at least 0.1 m, of the median; `apparent`: the window's mean side in metres per metre of
    depth), at most `max_points` (every s-th row and column of the frame, s as small as that allows: the same
    pixel grid every view, so a static view adds the same points). Add ``(max(row0 - 1, 0), max(col0 - 1, 0))``
    to get frame pixels."""
    r0, r1, c0, c1 = window
    pr0, pc0 = max(r0 - 1, 0), max(c0 - 1, 0)
    inner = cv2.erode(mask[pr0:r1 + 1, pc0:c1 + 1].view(np.uint8), CROSS, borderType=cv2.BORDER_CONSTANT,
                      borderValue=0)
    rows, cols = np.nonzero(inner)
    z = depth[pr0:r1 + 1, pc0:c1 + 1][rows, cols]
    good = (z > 1e-4) & (z < 0.999 * max_depth)  # NaN fails both
    n = np.count_nonzero(good)
    if n < MIN_POINTS:
        return rows, cols, z, good & False
    z_med = float(np.partition(z[good], n // 2)[n // 2])
    good &= np.abs(z - z_med) < max(0.1, DEPTH_BAND * apparent * z_med)
    if n > max_points:
        s = int(np.sqrt(n / max_points))
        keep = good
        while np.count_nonzero(keep) > max_points:
            s += 1
            keep = good & ((rows + pr0) % s == 0) & ((cols + pc0) % s == 0)
        good = keep
    return rows, cols, z, good


def _interior_points_each(depth: np.ndarray, seen: list[tuple[int, np.ndarray, tuple[int, int, int, int]]],
                          max_depth: float, per_px: float) -> tuple[np.ndarray, ...]:
    """`FrameView.interior_points` view by view (`interior_points`)."""
    parts = []
    for k, (_, mask, (r0, r1, c0, c1)) in enumerate(seen):
        rows, cols, z, good = interior_points(depth, mask, max_depth, (r0, r1, c0, c1), (r1 - r0 + c1 - c0) * per_px)
        parts.append((rows[good] + max(r0 - 1, 0), cols[good] + max(c0 - 1, 0), z[good],
                      np.full(np.count_nonzero(good), k, np.intp)))
    return (*(np.concatenate([p[j] for p in parts]) for j in range(4)),
            np.bincount(np.concatenate([p[3] for p in parts]), minlength=len(seen)))


def _contradicted(which: np.ndarray, past: np.ndarray, agree: np.ndarray, n: int) -> np.ndarray:
    """Per node 0..n-1 of the judged points (node `which`, `past` / `agree` each): whether free space
    contradicts more than `MOVED_SHARE` of those judged, `MIN_JUDGED` of them at least."""
    n_past = np.bincount(which, weights=past, minlength=n)
    n_judged = np.bincount(which, weights=past | agree, minlength=n)
    return (n_judged >= MIN_JUDGED) & (n_past > MOVED_SHARE * n_judged)


def spread(sizes: np.ndarray, most: int) -> np.ndarray:
    """Which of ``sum(sizes)`` items (runs of `sizes` each) to keep, in order: the indices of every k-th item of a
    run, at most `most` a run."""
    stride = np.maximum(-(-sizes // most), 1)
    kept = -(-sizes // stride)
    run = np.repeat(np.arange(len(sizes)), kept)
    return (np.cumsum(sizes) - sizes)[run] + (np.arange(len(run)) - (np.cumsum(kept) - kept)[run]) * stride[run]


def _voxel_keys(points: np.ndarray, voxel: np.ndarray, node: np.ndarray) -> np.ndarray:
    """Voxel keys that sort by node: the node's index above three voxel indices (`voxel`: each point's side)."""
    idx = np.floor(points / voxel[:, None]).astype(np.int64) + (1 << (_AXIS_BITS - 1))
    np.clip(idx, 0, (1 << _AXIS_BITS) - 1, out=idx)
    return ((node.astype(np.int64) << _NODE_SHIFT) | (idx[:, 0] << (2 * _AXIS_BITS)) | (idx[:, 1] << _AXIS_BITS)
            | idx[:, 2])


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R and translation t that take the points `src` (N, 3) closest to `dst` (N, 3) in the least
    squares, ``dst ~ src @ R.T + t`` (Kabsch; a reflection is never returned)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        vt[2] = -vt[2]
        r = vt.T @ u.T
    return r, cd - r @ cs


def register(model: np.ndarray, points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The rigid motion that takes a node's voxel points `model` (M, 3) onto a new view's `points` (N, 3): trimmed
    point-to-point ICP from no motion, `TRACK_POINTS` of the view's points at most (evenly spread) against every
    voxel. Each iteration matches every point to its nearest moved voxel within a reach that shrinks from
    `TRACK_REACH_M` to `tol` (a newly seen part of the object has no match) and solves for the motion of the
    matches (`kabsch`), until an iteration moves no point by more than `TRACK_STILL_M` or `TRACK_ITERS` have run.
    Returns R, t (``moved = model @ R.T + t``) and the share of the points within `tol` of the moved model (0 when
    too few matched)."""
    tree = cKDTree(model)
    points = points[spread(np.array([len(points)]), TRACK_POINTS)]
    r, t = np.eye(3), np.zeros(3)
    for reach in np.maximum(tol, TRACK_REACH_M * TRACK_SHRINK ** np.arange(TRACK_ITERS)):
        local = (points - t) @ r  # the points in the model's frame
        d, j = tree.query(local, distance_upper_bound=reach)
        ok = np.isfinite(d)
        if np.count_nonzero(ok) < MIN_JUDGED:
            return r, t, 0.0
        r_new, t_new = kabsch(model[j[ok]], points[ok])
        step = float(np.abs(local @ (r_new.T - r.T) + (t_new - t)).max())  # how far the update moves a point
        r, t = r_new, t_new
        if reach <= tol and step < TRACK_STILL_M:  # converged
            break
    return r, t, float(np.mean(np.isfinite(tree.query((points - t) @ r, distance_upper_bound=tol)[0])))


class FusedCentres:
    """The fused points of every node of one camera stream.

    The voxels of all nodes live in one table sorted by key (the node's index in the top bits): ``keys`` and
    ``points`` (N, 3), the first point that fell into each voxel. Per node: its box (``lo``, ``hi``; NaN before any
    point) of every point since its last start, voxel side, last view, how often it started again (``restarts``)
    and how often a move of it was tracked (``tracked``); its known size (``sizes``: length, width, height of its
    upright box, NaN where unknown; set by the caller) and which sides of its box a view bounded (``bound``).
    """

    def __init__(self, max_nodes: int, voxel: float = VOXEL_M, max_voxels: int = MAX_VOXELS):
        if max_nodes >= 1 << (63 - _NODE_SHIFT):  # the key past the last node's must fit too
            raise ValueError(f"max_nodes={max_nodes}: a voxel key holds at most {(1 << (63 - _NODE_SHIFT)) - 1} nodes")
        self.max_nodes, self.base_voxel, self.max_voxels = max_nodes, voxel, max_voxels
        self.reset()

    def reset(self) -> None:
        """Forget every node."""
        n = self.max_nodes
        self.keys = np.zeros(0, np.int64)
        self.points = np.zeros((0, 3))
        self.lo = np.full((n, 3), np.nan)
        self.hi = np.full((n, 3), np.nan)
        self.voxel = np.full(n, self.base_voxel)
        self.restarts = np.zeros(n, np.int64)
        self.tracked = np.zeros(n, np.int64)
        self.look = np.zeros((n, 2))
        self._centre = np.full((n, 3), np.nan)
        self.last_view: list[FrameView | None] = [None] * n
        self.sizes = np.full((n, 3), np.nan)
        """(max_nodes, 3) the known size of each node's object: the length and width of its upright box in plan
        (in either order) and its height (m); NaN: unknown (`completed`)."""
        self.bound = np.zeros((n, 6), bool)
        """(max_nodes, 6) whether a view bounded each side of the node's box (low x, y, z, high x, y, z): its
        points reached that side away from the frame's edge and from other masks (`BESIDE_PX`)."""
        self.turn = np.full(n, np.nan)
        """(max_nodes,) the plan turn (rad) of each node's voxels' minimum-area rectangle; NaN until asked for
        (`completed`) and again once its voxels change."""
        self.pixel = np.zeros(n)
        """(max_nodes,) the side of a pixel (m) at the node's median depth in its last view of known size."""

    # ------------------------------------------------------------------ queries
    def centre(self, node: int) -> np.ndarray | None:
        """World-frame centre of the node (`centres`), or None before any point."""
        return None if np.isnan(self._centre[node, 0]) else self._centre[node].copy()

    def reported(self, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes), 3) float32: the centres of `nodes` since their last update (NaN before any point)."""
        return self._centre[nodes].astype(np.float32)

    def centres(self, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes), 3) centres of the boxes of `nodes`. A compact node (box at most `COMPACT_M` long, not
        flat) is taken to be as deep as it is wide in plan: seen from one side, so that its box is shallower along
        the views' mean horizontal direction than across it, its centre lies that much further back along that
        direction. A flat object's box is its plan, seen from above: no completion."""
        size = self.hi[nodes] - self.lo[nodes]
        c = self.lo[nodes] + size / 2
        look = self.look[nodes]
        norm = np.hypot(look[:, 0], look[:, 1])
        v = look / np.maximum(norm, 1e-12)[:, None]
        deep = (np.abs(v) * size[:, :2]).sum(axis=1)  # the box's widths along and across v
        wide = (np.abs(v[:, ::-1]) * size[:, :2]).sum(axis=1)
        plan = np.max(size[:, :2], axis=1)
        complete = ((np.max(size, axis=1) <= COMPACT_M) & (size[:, 2] >= FLAT_SHARE * plan) & (norm > 0)
                    & (wide > deep))
        c[complete, :2] += ((wide - deep) / 2)[complete, None] * v[complete]
        sized = np.flatnonzero(np.isfinite(self.sizes[nodes, 0]) & np.isfinite(c[:, 0]))
        if len(sized):
            lo, hi = self.completed(nodes[sized])
            c[sized] = (lo + hi) / 2
        return c

    def completed(self, nodes) -> tuple[np.ndarray, np.ndarray]:
        """The boxes (low, high corners, (len(nodes), 3) each) of `nodes`, of known size (``sizes``) and with
        points, completed to it: to the box that the object's upright box of that size spans in the world, turned
        as the node's voxels lie in plan (their minimum-area rectangle), or as the world's axes where the points
        fit those clearly better (a round object's rectangle lies any way). Along each axis where the points' box
        is shorter, the remainder goes to the side no view bounded (``bound``), past the `EDGE_PX` pixels a bound
        side takes, and half to each side where neither was; where both were, along a horizontal axis, to the
        side facing away from the views (a box seen from its front hides its back), else nowhere. Which turn, and
        which known plan side lies along its first axis: those whose world box the points fit best (none beyond
        it, and its span where the views bounded both sides; "clearly": by a voxel); where both plan sides fit as
        well (within a voxel), the box is the mean of the two completions."""
        nodes = np.atleast_1d(np.asarray(nodes, np.int64))
        stale = nodes[np.isnan(self.turn[nodes])]
        if len(stale):
            firsts, ends = self._runs(stale)
            for i, first, last in zip(stale.tolist(), firsts.tolist(), ends.tolist(), strict=True):
                if last > first:
                    self.turn[i] = np.deg2rad(cv2.minAreaRect(self.points[first:last, :2].astype(np.float32))[2])
        lo, hi, sizes = self.lo[nodes], self.hi[nodes], self.sizes[nodes]
        seen, bound = hi - lo, self.bound[nodes]
        # four candidates a node: the rectangle's turn or none, each known plan side along the first axis
        turn = np.zeros((len(nodes), 4))
        turn[:, :2] = self.turn[nodes, None]
        a, b = sizes[:, [0, 1, 0, 1]], sizes[:, [1, 0, 1, 0]]
        cos, sin = np.abs(np.cos(turn)), np.abs(np.sin(turn))
        spans = np.empty((len(nodes), 4, 3))
        spans[..., 0], spans[..., 1], spans[..., 2] = cos * a + sin * b, sin * a + cos * b, sizes[:, 2, None]
        gap = spans[..., :2] - seen[:, None, :2]
        both = bound[:, :3] & bound[:, 3:]
        misfit = np.sum(np.maximum(-gap, 0.0) + np.abs(gap) * both[:, None, :2], axis=-1)
        misfit[np.isnan(turn)] = np.inf  # no rectangle yet: the world's axes only
        voxel = self.voxel[nodes, None]
        axes = misfit[:, 2:].min(axis=1, keepdims=True) < misfit[:, :2].min(axis=1, keepdims=True) - voxel
        misfit[:, :2][np.repeat(axes, 2, 1)] = np.inf  # the rectangle's turn unless the axes fit clearly better
        misfit[:, 2:][np.repeat(~axes, 2, 1)] = np.inf
        pick = misfit < misfit.min(axis=1, keepdims=True) + voxel
        short = np.where(np.isnan(spans), 0.0, np.maximum(spans - seen[:, None], 0.0))
        half = short / 2
        low, high = bound[:, None, :3], bound[:, None, 3:]
        either = low | high
        # a bound side's points end inside the mask's edge; an unbound pair halves the remainder
        give = np.where(either, np.minimum(EDGE_PX * self.pixel[nodes, None, None], half), half)
        rest = short - give * either
        look = self.look[nodes] / np.maximum(np.hypot(*self.look[nodes].T), 1e-12)[:, None]
        back = low & high
        back[..., 2] = False  # the rest of a pair of bound sides: to the back, along a horizontal axis
        lo_c = lo[:, None] - give * low - rest * (~low & high)
        hi_c = hi[:, None] + give * high + rest * (~high & low)
        along = np.concatenate([look, np.zeros((len(nodes), 1))], axis=1)[:, None]
        hi_c += rest * (back & (along >= LOOK_SHARE))
        lo_c -= rest * (back & (along <= -LOOK_SHARE))
        unbound = np.where(either, 0.0, give)
        lo_c -= unbound
        hi_c += unbound
        weight = pick / np.count_nonzero(pick, axis=1)[:, None]
        return (weight[..., None] * lo_c).sum(axis=1), (weight[..., None] * hi_c).sum(axis=1)

    def voxel_count(self, node: int) -> int:
        first, last = self._runs(np.array([node]))
        return int(last[0] - first[0])

    def _runs(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the voxels of each of `nodes` lie in the sorted table: (first, end) indices, one run a node."""
        nodes = np.asarray(nodes, np.int64)
        return tuple(np.searchsorted(self.keys, np.stack([nodes << _NODE_SHIFT, (nodes + 1) << _NODE_SHIFT])))

    def margin(self, nodes) -> np.ndarray:
        """How far outside the boxes of `nodes` a view shows their objects elsewhere: `APART_M`, or the box's
        longest side (a view of a large object's unseen part lies outside its box, but not that far)."""
        return np.maximum(APART_M, np.max(self.hi[nodes] - self.lo[nodes], axis=-1))

    def large(self, nodes) -> np.ndarray:
        """Whether the boxes of `nodes` are longer than `LARGE_M` (False before any point)."""
        return np.max(self.hi[nodes] - self.lo[nodes], axis=-1) > LARGE_M  # NaN compares False

    def holds(self, node: int, point: np.ndarray, cut: bool = False) -> bool:
        """Whether `point`, from a view too small to fuse (`cut`: reaching the frame's edge), is consistent with
        the node's box: within `margin` of it, or anywhere for a cut view of a `large` node. A small view can still
        say that the object is elsewhere."""
        if np.isnan(self.lo[node, 0]):
            return False
        if cut and self.large(node):
            return True
        m = self.margin(node)
        return bool(np.all(point >= self.lo[node] - m) and np.all(point <= self.hi[node] + m))

    def forget(self, nodes) -> None:
        """Drop the points of `nodes` (their objects moved; counted in ``restarts``)."""
        nodes = np.asarray(list(nodes), np.int64)
        if not len(nodes):
            return
        keep = ~np.isin(self.keys >> _NODE_SHIFT, nodes)
        self.keys, self.points = self.keys[keep], self.points[keep]
        self.lo[nodes] = self.hi[nodes] = np.nan
        self.voxel[nodes] = self.base_voxel
        self.restarts[nodes] += 1
        self.look[nodes] = 0.0
        self.bound[nodes] = False
        self.turn[nodes] = np.nan
        self._centre[nodes] = np.nan
        for i in nodes:
            self.last_view[i] = None

    # ------------------------------------------------------------------ update
    def update(self, depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, max_depth: float,
               seen: list[tuple[int, np.ndarray, tuple[int, int, int, int]]]) -> np.ndarray:
        """Add one frame's view of the nodes `seen` ((node index, mask, window) each, in increasing index) after
        the motion check; returns the indices of the nodes whose view had points enough to add."""
        intrinsics, extrinsics = np.array(intrinsics, np.float64), np.array(extrinsics, np.float64)
        per_px = 1.0 / (intrinsics[0, 0] + intrinsics[1, 1])
        if not seen:
            return np.zeros(0, np.int64)
        nodes, cut, thin = [], [], []
        view = FrameView.of(depth, intrinsics, extrinsics, seen)
        rows, cols, z, owner, counts = view.interior_points(seen, max_depth, per_px)
        enough = counts >= MIN_POINTS
        for (i, mask, window), fuse in zip(seen, enough, strict=True):
            if fuse:
                nodes.append(i)
                cut.append(touches_border(mask, window))
            elif not np.isnan(self.lo[i, 0]):  # checked all the same: the old points may lie beyond the sliver
                thin.append(i)
        if thin:
            thin = np.array(thin, np.int64)
            self.forget(thin[self._gone(thin, view)])
        if not nodes:
            return np.zeros(0, np.int64)
        nodes = np.array(nodes, np.int64)
        keep = enough[owner]
        owner = (np.cumsum(enough) - 1)[owner[keep]]
        points = backproject_pixels(rows[keep], cols[keep], z[keep], intrinsics, extrinsics)
        sizes = np.bincount(owner, minlength=len(nodes))
        starts = np.cumsum(sizes) - sizes
        p_lo, p_hi = np.minimum.reduceat(points, starts), np.maximum.reduceat(points, starts)
        moved, apart = self._moved(nodes, owner, points, p_lo, p_hi, view, np.array(cut))
        for j in np.flatnonzero(moved & ~apart):  # a move in view: tracked where a rigid motion explains it
            moved[j] = not self.tracks(int(nodes[j]), points[owner == j], view)
        self.forget(nodes[moved])
        self._add(nodes[owner], points)
        if np.isfinite(self.sizes[nodes, 0]).any():
            self._bound(nodes, owner, points, beside(view)[rows[keep], cols[keep]], p_lo, p_hi,
                        z[keep] * 2 * per_px)
        self.lo[nodes] = np.fmin(self.lo[nodes], p_lo)  # NaN (no box yet) gives way
        self.hi[nodes] = np.fmax(self.hi[nodes], p_hi)
        for i in nodes:
            self.last_view[i] = view
        ray = np.add.reduceat(points, starts)[:, :2] / sizes[:, None] - extrinsics[:2, 3]
        self.look[nodes] += ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        self._centre[nodes] = self.centres(nodes)
        return nodes

    def _bound(self, nodes: np.ndarray, owner: np.ndarray, points: np.ndarray, near_edge: np.ndarray,
               p_lo: np.ndarray, p_hi: np.ndarray, pixel: np.ndarray) -> None:
        """Update ``bound`` of the nodes of known size among `nodes` from their new points (`points` of
        ``nodes[owner]``, grouped by it; `near_edge` each: `beside`; boxes `p_lo`, `p_hi`; `pixel`: each point's
        pixel side in metres), before their boxes take them in; ``pixel`` keeps the view's mean pixel side. A side
        that the view extends by more than a voxel is bound when the view's points within a voxel of it include
        one not near an edge; one the view reaches within a voxel, bound if it was or the view bounds it."""
        voxel = self.voxel[nodes]
        reach = np.concatenate([-p_lo, p_hi], axis=1)  # each side's extreme, outwards
        clear = np.where(near_edge[:, None], -np.inf, np.concatenate([-points, points], axis=1))  # not near an edge
        starts = np.flatnonzero(np.concatenate([[True], owner[1:] != owner[:-1]]))
        bounds = np.zeros((len(nodes), 6), bool)
        bounds[owner[starts]] = (np.maximum.reduceat(clear, starts, axis=0)
                                 >= (reach - voxel[:, None])[owner[starts]])  # a clear point within a voxel of it
        held = np.concatenate([-self.lo[nodes], self.hi[nodes]], axis=1)  # NaN before any point: every side grows
        grows = ~(reach <= held + voxel[:, None])
        sized = np.isfinite(self.sizes[nodes, 0])
        new = np.where(grows, bounds, self.bound[nodes] | ((reach >= held - voxel[:, None]) & bounds))
        self.bound[nodes[sized]] = new[sized]
        count = np.bincount(owner, minlength=len(nodes))
        self.pixel[nodes[sized]] = (np.bincount(owner, weights=pixel, minlength=len(nodes)) / count)[sized]

    def tracks(self, node: int, points: np.ndarray, view: FrameView) -> bool:
        """Whether a rigid motion of the node's voxels explains its new view (`points`, seen in `view`): `register`
        them onto the points; kept when `TRACK_SHARE` of the points then lie on the moved voxels and the view does
        not see through them (`judge`). A kept motion moves every voxel of the node, its box and its views'
        direction with it (counted in ``tracked``)."""
        lo, hi = (int(e[0]) for e in self._runs(np.array([node])))
        if hi - lo < MIN_JUDGED:
            return False
        held, voxel = self.points[lo:hi], float(self.voxel[node])
        r, t, share = register(held, points, TRACK_TOL_M + voxel / 2)
        if share < TRACK_SHARE:
            return False
        moved = held @ r.T + t
        probe = moved[spread(np.array([hi - lo]), JUDGED_POINTS)]
        past, agree = judge([view], np.zeros(len(probe), np.intp), np.full(len(probe), node), probe,
                            slack=0.5 * voxel, coarse_m=COARSE_VOXELS * voxel)
        if _contradicted(np.zeros(len(probe), np.intp), past, agree, 1)[0]:
            return False
        keys, first = np.unique(_voxel_keys(moved, np.full(len(moved), voxel), np.full(len(moved), node)),
                                return_index=True)  # the node's keys stay one run of the sorted table
        self.keys = np.concatenate([self.keys[:lo], keys, self.keys[hi:]])
        self.points = np.concatenate([self.points[:lo], moved[first], self.points[hi:]])
        self.lo[node], self.hi[node] = moved.min(axis=0), moved.max(axis=0)
        self.look[node] = r[:2, :2] @ self.look[node]
        self.turn[node] = np.nan
        self.tracked[node] += 1
        return True

    def _moved(self, nodes: np.ndarray, owner: np.ndarray, points: np.ndarray, p_lo: np.ndarray,
               p_hi: np.ndarray, view: FrameView, cut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per node of `nodes`: whether its new points (`points` of ``nodes[owner]``, boxes `p_lo`, `p_hi`, seen
        in `view`; `cut`: reaching the frame's edge) say that its object moved, and whether they lie far apart
        from its box (a jump, not a move in view)."""
        lo, hi = self.lo[nodes], self.hi[nodes]
        known = ~np.isnan(lo[:, 0])
        if not known.any():
            return known, known
        longest = np.max(hi - lo, axis=-1)  # `margin` and `large` of each
        m = np.maximum(APART_M, longest)[:, None]
        apart = known & ~(cut & (longest > LARGE_M)) & ((p_hi < lo - m) | (p_lo > hi + m)).any(axis=1)
        n = len(nodes)
        # The node's voxels against the new view (view 0) ...
        idx, own = self._judged_voxels(nodes, known)
        # ... and the new points against each node's last view (views 1..).
        pick = spread(np.bincount(owner, minlength=n), JUDGED_POINTS)
        pick = pick[known[owner[pick]]]
        views, slot = [view], {}
        for v in [self.last_view[i] for i in nodes[known].tolist()]:  # nodes seen together share their last view
            if id(v) not in slot:
                slot[id(v)] = len(views)
                views.append(v)
        last = np.zeros(n, np.intp)
        last[known] = [slot[id(self.last_view[i])] for i in nodes[known].tolist()]
        which = np.concatenate([own, owner[pick]])
        voxel = self.voxel[nodes[which]]
        past, agree = judge(views, np.concatenate([np.zeros(len(own), np.intp), last[owner[pick]]]), nodes[which],
                            np.concatenate([self.points[idx], points[pick]]),
                            slack=np.concatenate([0.5 * voxel[:len(own)], np.zeros(len(pick))]),
                            coarse_m=COARSE_VOXELS * voxel)
        return apart | (known & _contradicted(which, past, agree, n)), apart

    def _judged_voxels(self, nodes: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The voxels the motion check projects of each node of `nodes` with `known` points: `JUDGED_POINTS` of
        each at most, evenly spread; (their indices in ``points``, their node's position in `nodes`)."""
        first, last = self._runs(nodes)
        count = np.where(known, last - first, 0)
        keep = spread(count, JUDGED_POINTS)  # positions in the nodes' runs of the table, one after another
        ends = np.cumsum(count)
        own = np.searchsorted(ends, keep, side="right")
        return keep - (ends - count)[own] + first[own], own

    def _gone(self, nodes: np.ndarray, view: FrameView) -> np.ndarray:
        """Per node of `nodes` seen in `view` too thinly to add points (a door seen edge-on, a sliver): whether the
        view sees through the node's voxels, so that its object has moved away from them."""
        known = ~np.isnan(self.lo[nodes, 0])
        if not known.any():
            return known
        idx, own = self._judged_voxels(nodes, known)
        voxel = self.voxel[nodes[own]]
        past, agree = judge([view], np.zeros(len(own), np.intp), nodes[own], self.points[idx], slack=0.5 * voxel,
                            coarse_m=COARSE_VOXELS * voxel)
        return known & _contradicted(own, past, agree, len(nodes))

    def _add(self, node: np.ndarray, points: np.ndarray) -> None:
        """Add the points (N, 3) of nodes `node` (N,) whose voxels are new; coarsen the nodes past `MAX_VOXELS`."""
        keys = _voxel_keys(points, self.voxel[node], node)
        if len(self.keys):  # only the points of voxels not held yet (most of a static object's are)
            new = self.keys[np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)] != keys
            if not new.any():
                return
            keys, points, node = keys[new], points[new], node[new]
        self.turn[np.unique(node)] = np.nan
        keys, first = np.unique(keys, return_index=True)
        at = np.searchsorted(self.keys, keys)
        self.keys = np.insert(self.keys, at, keys)
        self.points = np.insert(self.points, at, points[first], axis=0)
        big = np.flatnonzero(self._voxel_counts() > self.max_voxels)
        while len(big):
            self.voxel[big] *= 2
            node_of = self.keys >> _NODE_SHIFT
            coarse = np.isin(node_of, big)
            keys = self.keys.copy()
            keys[coarse] = _voxel_keys(self.points[coarse], self.voxel[node_of[coarse]], node_of[coarse])
            self.keys, first = np.unique(keys, return_index=True)
            self.points = self.points[first]
            big = np.flatnonzero(self._voxel_counts() > self.max_voxels)

    def _voxel_counts(self) -> np.ndarray:
        """(max_nodes,) how many voxels each node holds."""
        first, end = self._runs(np.arange(self.max_nodes))
        return end - first
