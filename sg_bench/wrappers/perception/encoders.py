"""Node appearance: what ``e_i`` holds in the observation.

- ``"crop"`` (default, `CropStore`): the last-seen RGB crop of each node (and the whole image, resized, for
  the root), for a learned encoder inside the agent. No pretrained weights needed.
- `DinoV2Encoder`: frozen DINOv2 features through ``transformers`` (optional extra ``perception``): the
  average of patch features inside each node's mask, and the CLS token for the root, as in the paper.
"""

from __future__ import annotations

import numpy as np

from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception.geometry import crop_resize, crop_squares, resize


class CropStore:
    kind = "crop"

    def __init__(self, size: int = 32):
        if not 8 <= size <= 224:
            raise ConfigError(f"crop_size={size} must be within [8, 224]")
        self.size = size
        self.shape = (size, size, 3)

    def encode(self, rgb: np.ndarray, bboxes: list[np.ndarray], masks: list[np.ndarray]) -> list[np.ndarray]:
        squares = crop_squares(np.array(bboxes, np.float32), *rgb.shape[:2]).tolist() if bboxes else []
        return [crop_resize(rgb, b, self.size, square=q) for b, q in zip(bboxes, squares, strict=True)]

    def encode_image(self, rgb: np.ndarray) -> np.ndarray:
        return resize(rgb, self.size)


class DinoV2Encoder:
    """Frozen DINOv2 from a local ``transformers`` checkpoint (or an already built ``Dinov2Model``).

    Args:
        model: a folder with a checkpoint, or a ``transformers.Dinov2Model`` instance.
        image_size: the side the image is resized to (a multiple of the patch size).
    """

    kind = "embedding"

    def __init__(self, model, image_size: int = 224, device: str = "cpu"):
        try:
            import torch
            from transformers import Dinov2Model
        except ImportError as exc:
            raise ImportError("DinoV2Encoder needs torch and transformers: pip install 'sg-bench[perception]'") from exc
        self._torch = torch
        self.model = (Dinov2Model.from_pretrained(model, local_files_only=True) if isinstance(model, str) else model)
        self.model = self.model.to(device).eval()
        self.patch = self.model.config.patch_size
        self.image_size = image_size - image_size % self.patch
        self.device = device
        self.shape = (self.model.config.hidden_size,)
        self._cache = None

    def _features(self, rgb: np.ndarray):
        # One forward pass serves the root and every node of a frame; the cache is keyed by the frame's content
        # (an env may render each frame into the same buffer, and a freed frame's address is reused).
        if self._cache is not None and np.array_equal(self._cache[0], rgb):
            return self._cache[1]
        img = resize(rgb, self.image_size).astype(np.float32) / 255.0
        mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
        x = self._torch.from_numpy(((img - mean) / std).transpose(2, 0, 1)[None].astype(np.float32)).to(self.device)
        with self._torch.no_grad():
            hidden = self.model(pixel_values=x).last_hidden_state[0]
        g = self.image_size // self.patch
        out = hidden[0].cpu().numpy(), hidden[1:1 + g * g].reshape(g, g, -1).cpu().numpy()
        self._cache = (np.array(rgb, copy=True), out)
        return out

    def encode(self, rgb: np.ndarray, bboxes, masks) -> list[np.ndarray]:
        _, patches = self._features(rgb)
        g = patches.shape[0]
        out = []
        for mask in masks:
            h, w = mask.shape
            ys = (np.arange(g) + 0.5) * h / g
            xs = (np.arange(g) + 0.5) * w / g
            m = mask[ys.astype(int)[:, None], xs.astype(int)[None, :]]
            if not m.any():  # a mask smaller than a patch: the patch holding its centre
                r, c = np.argwhere(mask).mean(axis=0)
                m = np.zeros((g, g), bool)
                m[min(int(r * g / h), g - 1), min(int(c * g / w), g - 1)] = True
            out.append(patches[m].mean(axis=0).astype(np.float32))
        return out

    def encode_image(self, rgb: np.ndarray) -> np.ndarray:
        return self._features(rgb)[0].astype(np.float32)
