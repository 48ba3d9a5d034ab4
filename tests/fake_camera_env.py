"""A tiny env with the sg_bench camera contract and no MuJoCo: flat square objects under a downward camera.

The camera looks straight down from 1 m; the action moves it along x, so objects leave and re-enter the view.
Depth: 1 m for the table, 1 m - height for an object's top face. Objects are squares, or diamonds
(``|dx| + |dy| <= half size``) when a fifth element says ``"diamond"``.

`occluder` ``(x, y, half_x, half_y, height, bleed)``: a rectangle (instance "arm", not in the vocabulary) drawn
over everything at its height; its top `bleed` rows keep the segmentation of what lies under them, as a real
renderer's segmentation pass can disagree with its depth pass by a row at an occlusion boundary (seen on
gymnasium's Pusher-v5: the object's mask's bottom row held the arm's depth).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

H = W = 64
F = 64.0  # focal length (px): the image spans 1 m at 1 m depth


class FakeCameraEnv(gym.Env):
    camera_names = ("cam",)
    instruction = "put the red cube on the blue plate"
    vocabulary = {"cube": ("cube", "red cube"), "plate": ("plate", "dish"), "lamp": ("lamp",)}

    def __init__(self, objects=None, occluder=None):
        # name -> (x, y, half size, height[, shape])
        self.objects = objects or {"cube": (0.0, 0.0, 0.05, 0.1), "plate": (0.8, 0.2, 0.1, 0.02),
                                   "lamp": (0.0, -0.3, 0.05, 0.3)}
        self.occluder = occluder
        self.object_names = {k + 1: n for k, n in enumerate(self.objects)}
        if occluder is not None:
            self.object_names[len(self.objects) + 1] = "arm"
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Dict({
            "cam_rgb": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "cam_depth": spaces.Box(0.0, 10.0, (H, W), np.float32),
            "cam_segmentation": spaces.Box(0, len(self.object_names), (H, W), np.int32),
            "cam_intrinsics": spaces.Box(-np.inf, np.inf, (3, 3), np.float32),
            "cam_extrinsics": spaces.Box(-np.inf, np.inf, (4, 4), np.float32),
        })
        self.cam_x = 0.0

    def extrinsics(self):
        t = np.eye(4, dtype=np.float32)
        t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down: camera z = world -z
        t[:3, 3] = [self.cam_x, 0.0, 1.0]
        return t

    def _obs(self):
        u = (np.arange(W) + 0.5 - W / 2) / F
        v = (np.arange(H) + 0.5 - H / 2) / F
        wx = self.cam_x + u[None, :].repeat(H, 0)
        wy = -v[:, None].repeat(W, 1)
        depth = np.ones((H, W), np.float32)
        seg = np.zeros((H, W), np.int32)
        rgb = np.full((H, W, 3), 200, np.uint8)
        for k, (x, y, s, h, *shape) in enumerate(self.objects.values()):
            if shape == ["diamond"]:
                inside = np.abs(wx - x) + np.abs(wy - y) <= s
            else:
                inside = (np.abs(wx - x) <= s) & (np.abs(wy - y) <= s)
            depth[inside] = 1.0 - h
            seg[inside] = k + 1
            rgb[inside] = (50 * (k + 1)) % 255
        if self.occluder is not None:
            x, y, sx, sy, h, bleed = self.occluder
            inside = (np.abs(wx - x) <= sx) & (np.abs(wy - y) <= sy)
            rows = np.flatnonzero(inside.any(axis=1))
            depth[inside] = 1.0 - h
            rgb[inside] = 30
            under = seg.copy()
            seg[inside] = len(self.objects) + 1
            if bleed and len(rows):
                top = np.zeros_like(inside)
                top[rows[0]:rows[0] + bleed] = True
                seg[inside & top] = under[inside & top]
        k = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]], np.float32)
        return {"cam_rgb": rgb, "cam_depth": depth, "cam_segmentation": seg, "cam_intrinsics": k,
                "cam_extrinsics": self.extrinsics()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cam_x = 0.0
        return self._obs(), {}

    def step(self, action):
        self.cam_x += float(action[0])
        return self._obs(), 0.0, False, False, {}
