"""Graph node centroids in the robot base's frame, from the odometry pose the proprioception carries.

The wrapper's centroids are in the world frame (the paper's, anchored by odometry); an agent with
``obs.centroid_frame="body"`` reads each one as seen from where the robot stands now. The same information: the
rotation and offset come from the ``base_pose`` part (x, y, yaw) of the agent's own ``proprio``. One function
serves the training statistics and every forward pass, so training and test read the same numbers.
"""

from __future__ import annotations

import torch

BASE_POSE_AT = "base_pose_at"
"""The statistics entry of ``sg_node_centroid`` that holds where the base pose sits in ``proprio``."""


def centroids_in_base_frame(centroid: torch.Tensor, mask: torch.Tensor, proprio: torch.Tensor,
                            at: int) -> torch.Tensor:
    """centroid (..., N, 3) world, mask (..., N), proprio (..., P) with (x, y, yaw) at ``at`` -> (..., N, 3) in
    the base frame (x forward, y left, z as the world's, the Spot envs' ``state_frame="body"``); absent nodes 0."""
    x, y, yaw = proprio[..., at, None], proprio[..., at + 1, None], proprio[..., at + 2, None]
    c, s = torch.cos(yaw), torch.sin(yaw)
    dx, dy = centroid[..., 0] - x, centroid[..., 1] - y
    out = torch.stack([c * dx + s * dy, -s * dx + c * dy, centroid[..., 2]], dim=-1)
    return torch.where(mask[..., None] > 0, out, torch.zeros((), dtype=out.dtype))
