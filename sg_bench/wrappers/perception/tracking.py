"""Persistent node identities: which existing node each detection of the current frame belongs to.

Algorithm 1 of the paper: existing nodes are updated from a tracker; a detection starts a new node only when
its mask overlaps every tracked node's mask by less than ``tau_m``. Trackers here:

- `InstanceTracker`: the detector's own instance ids (simulator segmentation): identities never swap.
- `ReprojectionTracker`: for detectors without ids; a node claims the detection of its entity whose mask holds
  the projection of the node's remembered 3-D centroid, or that overlaps the node's last mask.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sg_bench.envs.rendering import project_points
from sg_bench.wrappers.adapters import CameraFrame
from sg_bench.wrappers.perception.detectors import Detection


@dataclass
class Node:
    entity: int
    instance_id: int | None
    bbox: np.ndarray = field(default_factory=lambda: np.zeros(4, np.float32))
    centroid: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    appearance: np.ndarray | None = None
    mask: np.ndarray | None = None
    """Mask in the frame it was last seen in."""
    last_seen: int = -1
    visible: bool = False


class Tracker(Protocol):
    def assign(self, nodes: list[Node], detections: list[Detection], frame: CameraFrame) -> dict[int, int]:
        """node index -> detection index for the nodes seen in this frame."""


def mask_overlap(det_mask: np.ndarray, node_mask: np.ndarray) -> float:
    """Fraction of the detection's mask covered by the node's mask (0 when either is empty)."""
    area = det_mask.sum()
    return float((det_mask & node_mask).sum() / area) if area else 0.0


class InstanceTracker:
    def assign(self, nodes, detections, frame):
        by_id = {d.instance_id: j for j, d in enumerate(detections) if d.instance_id is not None}
        return {i: by_id[n.instance_id] for i, n in enumerate(nodes) if n.instance_id in by_id}


class ReprojectionTracker:
    """Args: min_overlap: mask overlap with the node's last mask that also claims a detection."""

    def __init__(self, min_overlap: float = 0.3):
        self.min_overlap = min_overlap

    def assign(self, nodes, detections, frame):
        if not nodes or not detections:
            return {}
        h, w = frame.rgb.shape[:2]
        cents = np.array([n.centroid for n in nodes], dtype=np.float64)
        uv, z = project_points(cents, frame.intrinsics, frame.extrinsics)
        scores = np.zeros((len(nodes), len(detections)))
        for i, node in enumerate(nodes):
            if node.last_seen < 0:
                continue
            u, v = uv[i]
            inside = z[i] > 0 and 0 <= u < w and 0 <= v < h
            for j, det in enumerate(detections):
                if det.entity != node.entity:
                    continue
                s = 0.0
                if inside and det.mask[int(v), int(u)]:
                    s = 1.0
                if node.mask is not None and node.mask.shape == det.mask.shape:
                    overlap = mask_overlap(det.mask, node.mask)
                    if overlap >= self.min_overlap:
                        s = max(s, overlap)
                scores[i, j] = s
        out = {}
        for flat in np.argsort(-scores, axis=None):
            i, j = divmod(int(flat), len(detections))
            if scores[i, j] <= 0:
                break
            if i not in out and j not in out.values():
                out[i] = j
        return out
