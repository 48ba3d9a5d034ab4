"""Persistent node identities: which existing node each detection of the current frame belongs to.

Algorithm 1 of the paper: existing nodes are updated from a tracker; a detection starts a new node only when
its mask overlaps every tracked node's mask by less than ``tau_m``. Trackers here:

- `InstanceTracker`: the detector's own instance ids (simulator segmentation): identities never swap.
- `ReprojectionTracker`: for detectors without ids; a node claims the detection of its entity whose mask holds
  the projection of the node's remembered 3-D centroid, or that overlaps the node's last mask, or, failing
  both, whose 3-D centroid lies within ``max_distance`` of the node's. Nodes only ever claim detections of
  their own entity, so identities never swap between entities.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sg_bench.envs.rendering import project_points
from sg_bench.wrappers.perception.detectors import Detection
from sg_bench.wrappers.perception.frame import CameraFrame
from sg_bench.wrappers.perception.geometry import robust_centroid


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
    centroid_trusted: bool = False
    """The centroid came from a view that `SceneGraphConfig.edge_hold` trusts (not a small mask cut by the edge)."""
    centroid_offset: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    """The perception noise's offset of the reported centre (`PerceptionNoise`), drawn at the node's last view."""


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
    """Args:
        min_overlap: mask overlap with the node's last mask that claims a detection.
        max_distance: 3-D distance (m) between centroids that claims a detection when nothing else does.
    """

    def __init__(self, min_overlap: float = 0.3, max_distance: float = 0.15):
        self.min_overlap, self.max_distance = min_overlap, max_distance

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
        out = self._greedy(scores)
        # Nodes still unclaimed: nearest detection of the same entity in 3-D.
        free_nodes = [i for i, n in enumerate(nodes) if i not in out and n.last_seen >= 0]
        free_dets = [j for j in range(len(detections)) if j not in out.values()]
        if free_nodes and free_dets:
            dist = np.full((len(nodes), len(detections)), np.inf)
            for j in free_dets:
                c = robust_centroid(frame.depth, detections[j].mask, frame.intrinsics, frame.extrinsics,
                                    frame.max_depth)
                if c is None:
                    continue
                for i in free_nodes:
                    if nodes[i].entity == detections[j].entity:
                        dist[i, j] = np.linalg.norm(c - nodes[i].centroid)
            close = np.where(dist < self.max_distance, 1.0 / (1.0 + dist), 0.0)
            out.update(self._greedy(close, taken=set(out.values())))
        return out

    @staticmethod
    def _greedy(scores: np.ndarray, taken: set | None = None) -> dict[int, int]:
        out, taken = {}, set(taken or ())
        for flat in np.argsort(-scores, axis=None):
            i, j = divmod(int(flat), scores.shape[1])
            if scores[i, j] <= 0:
                break
            if i not in out and j not in taken:
                out[i] = j
                taken.add(j)
        return out
