"""Pictures of what the scene graph holds: boxes on the camera image and a top-down map of the centroids.

`graph_frame` returns one RGB frame: the camera image (boxes of the visible nodes, one colour per node) beside
a top-down map of the world (x up, y left, as seen from above) with every node's centroid: a filled square
while visible, a hollow one while only remembered, and the camera as a white dot.
"""

from __future__ import annotations

import numpy as np

# Okabe-Ito colour-blind-safe palette, then a few more.
PALETTE = np.array([[230, 159, 0], [86, 180, 233], [0, 158, 115], [240, 228, 66], [0, 114, 178], [213, 94, 0],
                    [204, 121, 167], [255, 255, 255], [150, 150, 150], [120, 60, 20]], dtype=np.uint8)


def _rect(img, r0, r1, c0, c1, color, filled=False, thickness=1):
    h, w = img.shape[:2]
    r0, r1, c0, c1 = max(r0, 0), min(r1, h - 1), max(c0, 0), min(c1, w - 1)
    if r1 < r0 or c1 < c0:
        return
    if filled:
        img[r0:r1 + 1, c0:c1 + 1] = color
        return
    t = thickness
    img[r0:r0 + t, c0:c1 + 1] = color
    img[max(r1 - t + 1, 0):r1 + 1, c0:c1 + 1] = color
    img[r0:r1 + 1, c0:c0 + t] = color
    img[r0:r1 + 1, max(c1 - t + 1, 0):c1 + 1] = color


def graph_frame(rgb: np.ndarray, obs: dict, camera_xyz: np.ndarray, bounds=((-0.1, 1.0), (-0.55, 0.55)),
                scale: int = 2) -> np.ndarray:
    """(H*scale, 2*H*scale, 3) uint8: the annotated camera image and the top-down map, side by side."""
    img = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1).copy()
    h, w = img.shape[:2]
    for i in np.flatnonzero(obs["sg_node_mask"]):
        if obs["sg_node_visible"][i]:
            x0, x1, y0, y1 = obs["sg_node_bbox"][i]
            _rect(img, int(y0 * h), int(y1 * h) - 1, int(x0 * w), int(x1 * w) - 1, PALETTE[i % len(PALETTE)],
                  thickness=scale)
    top = np.full((h, h, 3), 40, np.uint8)
    (xlo, xhi), (ylo, yhi) = bounds

    def to_px(p):
        return int((xhi - p[0]) / (xhi - xlo) * (h - 1)), int((yhi - p[1]) / (yhi - ylo) * (h - 1))

    r, c = to_px(np.zeros(2))
    _rect(top, r - 2, r + 2, c - 2, c + 2, np.array([90, 90, 90], np.uint8), filled=True)  # robot base / origin
    for i in np.flatnonzero(obs["sg_node_mask"]):
        r, c = to_px(obs["sg_node_centroid"][i])
        s = 2 * scale
        _rect(top, r - s, r + s, c - s, c + s, PALETTE[i % len(PALETTE)], filled=bool(obs["sg_node_visible"][i]),
              thickness=scale)
    r, c = to_px(camera_xyz)
    _rect(top, r - scale, r + scale, c - scale, c + scale, np.array([255, 255, 255], np.uint8), filled=True)
    return np.concatenate([img, top], axis=1)
