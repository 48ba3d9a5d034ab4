"""Object detectors for the scene graph: masks of task-relevant objects in one frame, pluggable.

- `GroundTruthDetector` (default for simulators): the renderer's instance segmentation, mapped to entities
  through the env vocabulary. It also reports instance ids, which `InstanceTracker` uses as a perfect tracker.
- `GroundingDINODetector`: open-vocabulary boxes from a local Grounding DINO checkpoint through
  ``transformers`` (optional extra ``perception``); masks are the boxes (no SAM here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception.frame import CameraFrame


@dataclass
class Detection:
    mask: np.ndarray
    """(H, W) bool."""
    entity: int
    """Index into the wrapper's entity list."""
    score: float = 1.0
    instance_id: int | None = None
    """The source's own identity for the object, when it has one (simulator segmentation)."""


class Detector(Protocol):
    def detect(self, frame: CameraFrame, entities: list[str], entity_objects: dict[str, list[str]]) -> list[Detection]:
        ...


class GroundTruthDetector:
    """Instance segmentation from the simulator: one detection per visible instance naming an entity.

    Args:
        min_pixels: instances covering fewer pixels are not detected (a sliver at the image edge).
    """

    def __init__(self, min_pixels: int = 4):
        self.min_pixels = min_pixels
        self._lut_key = None
        self._lut = None

    def _entity_lut(self, frame: CameraFrame, entities, entity_objects) -> np.ndarray:
        key = (id(frame.instance_names), tuple(entities), tuple(tuple(entity_objects.get(e, ())) for e in entities))
        if key != self._lut_key:
            lut = np.full(max(frame.instance_names, default=0) + 1, -1, dtype=np.int64)
            for iid, name in frame.instance_names.items():
                for e, ent in enumerate(entities):
                    if name in entity_objects.get(ent, ()):
                        lut[iid] = e
                        break
            self._lut_key, self._lut = key, lut
        return self._lut

    def detect(self, frame: CameraFrame, entities: list[str], entity_objects: dict[str, list[str]]) -> list[Detection]:
        if frame.segmentation is None:
            raise ConfigError("GroundTruthDetector needs instance segmentation in the camera frame; this source has "
                              "none: use a learned detector (GroundingDINODetector)")
        lut = self._entity_lut(frame, entities, entity_objects)
        seg = frame.segmentation
        counts = np.bincount(seg[(seg > 0) & (seg < len(lut))], minlength=len(lut))  # pixels of each named id
        ids = np.flatnonzero((lut >= 0) & (counts >= self.min_pixels))
        masks = seg == ids[:, None, None]  # every mask in one pass
        return [Detection(mask, int(lut[iid]), 1.0, iid) for iid, mask in zip(ids.tolist(), masks, strict=True)]


class GroundingDINODetector:
    """Grounding DINO through ``transformers`` from a local checkpoint (weights are never downloaded).

    Args:
        model_path: a folder with a ``transformers`` Grounding DINO checkpoint.
        box_threshold, text_threshold: the usual Grounding DINO thresholds.
    """

    def __init__(self, model_path: str, box_threshold: float = 0.35, text_threshold: float = 0.25, device: str = "cpu"):
        try:
            import torch
            from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor
        except ImportError as exc:
            raise ImportError("GroundingDINODetector needs torch and transformers: "
                              "pip install 'sg-bench[perception]'") from exc
        self._torch = torch
        self.processor = AutoProcessor.from_pretrained(model_path, local_files_only=True)
        model = AutoModelForZeroShotObjectDetection.from_pretrained(model_path, local_files_only=True)
        self.model = model.to(device).eval()
        self.box_threshold, self.text_threshold, self.device = box_threshold, text_threshold, device

    def detect(self, frame: CameraFrame, entities: list[str], entity_objects=None) -> list[Detection]:
        text = ". ".join(entities) + "."
        inputs = self.processor(images=frame.rgb, text=text, return_tensors="pt").to(self.device)
        with self._torch.no_grad():
            outputs = self.model(**inputs)
        h, w = frame.rgb.shape[:2]
        result = self.processor.post_process_grounded_object_detection(
            outputs, inputs.input_ids, threshold=self.box_threshold, text_threshold=self.text_threshold,
            target_sizes=[(h, w)])[0]
        out = []
        for box, score, label in zip(result["boxes"].tolist(), result["scores"].tolist(), result["labels"],
                                     strict=True):
            if label not in entities:
                continue
            x0, y0, x1, y1 = (int(round(v)) for v in box)
            mask = np.zeros((h, w), dtype=bool)
            mask[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = True
            if mask.any():
                out.append(Detection(mask, entities.index(label), float(score)))
        return out
