"""A detector that sees only RGB: a small segmentation network trained on a task's own frames, in CPU minutes.

`train_segmenter` fits `SegmenterNet` (a three-level U-Net, about 0.1 M parameters) to per-pixel object labels
from (rgb, instance segmentation) pairs: a store's camera frames (`sg_bench.data.graph_cache.frames_from_store`),
or frames gathered from any MuJoCo env through its adapter (``benchmarks/learned_detector.py``). The classes are
the objects' names (the simulator's instance names), so one network serves every instruction over the same
objects. `LearnedDetector` loads the saved file and plugs into
the wrapper's detector slot (``SceneGraphObservation(env, detector=LearnedDetector(path))``, or the config's
``detector="learned:PATH"``): it reads ``frame.rgb`` alone, never the segmentation, and reports no instance ids,
so the graph tracks its nodes by reprojection. `detection_quality` measures it against the simulator's masks.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception.detectors import Detection
from sg_bench.wrappers.perception.frame import CameraFrame

IOU_MATCH = 0.5
"""A predicted mask detects an object when their intersection over union reaches this."""


def _torch():
    try:
        import torch
        from torch import nn
    except ImportError as exc:  # torch comes with the agents' extra
        raise ImportError("the learned detector needs torch: pip install 'sg-bench[agents]'") from exc
    return torch, nn


def segmenter_net(classes: int, width: int = 16):
    """(N, 3, H, W) floats in [-1, 1] -> (N, classes + 1, H, W) logits (class 0: no object of interest)."""
    torch, nn = _torch()

    def block(c_in, c_out):
        return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.GroupNorm(4, c_out), nn.SiLU(),
                             nn.Conv2d(c_out, c_out, 3, padding=1), nn.GroupNorm(4, c_out), nn.SiLU())

    class SegmenterNet(nn.Module):
        def __init__(self):
            super().__init__()
            w = width
            self.e1, self.e2, self.e3 = block(3, w), block(w, 2 * w), block(2 * w, 4 * w)
            self.u2, self.d2 = nn.ConvTranspose2d(4 * w, 2 * w, 2, 2), block(4 * w, 2 * w)
            self.u1, self.d1 = nn.ConvTranspose2d(2 * w, w, 2, 2), block(2 * w, w)
            self.head = nn.Conv2d(w, classes + 1, 1)

        def forward(self, x):
            a = self.e1(x)
            b = self.e2(nn.functional.max_pool2d(a, 2))
            c = self.e3(nn.functional.max_pool2d(b, 2))
            b = self.d2(torch.cat([self.u2(c), b], 1))
            return self.head(self.d1(torch.cat([self.u1(b), a], 1)))

    return SegmenterNet()


def labels_of(segmentation: np.ndarray, instance_names: dict[int, str], classes: list[str]) -> np.ndarray:
    """(..., H, W) instance ids -> class labels (1 + the index of the instance's name in `classes`, else 0)."""
    lut = np.zeros(max(instance_names, default=0) + 2, np.int64)
    for iid, name in instance_names.items():
        if name in classes:
            lut[iid] = 1 + classes.index(name)
    seg = np.clip(segmentation, 0, len(lut) - 1)
    return lut[seg]


def train_segmenter(rgb: np.ndarray, segmentation: np.ndarray, instance_names: dict[int, str], out,
                    classes: list[str] | None = None, *, steps: int = 1500, batch_size: int = 32, seed: int = 0,
                    width: int = 16) -> dict:
    """Fit a `SegmenterNet` to the frames' object labels and save it to `out` (a ``.pt`` file with its classes);
    returns what the training did (frames, classes, loss every 100 steps, CPU seconds)."""
    torch, nn = _torch()
    classes = sorted(set(instance_names.values())) if classes is None else list(classes)
    if not classes:
        raise ConfigError("no object names to learn: the frames' instance names are empty")
    labels = torch.as_tensor(labels_of(segmentation, instance_names, classes))
    images = torch.as_tensor(rgb)
    c0 = time.process_time()
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = segmenter_net(len(classes), width)
    # Object pixels are rare (a few per cent of a frame): weight each class by the inverse root of its share.
    share = torch.bincount(labels.flatten(), minlength=len(classes) + 1).double()
    weight = (share.sum() / share.clamp_min(1)).sqrt()
    weight = (weight / weight[0]).float()
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-5)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    net.train()
    for step in range(steps):
        idx = torch.randint(len(images), (min(batch_size, len(images)),), generator=gen)
        x = images[idx].permute(0, 3, 1, 2).float() / 127.5 - 1.0
        if torch.rand((), generator=gen) < 0.5:  # a mirrored frame is another plausible view
            x, y = x.flip(-1), labels[idx].flip(-1)
        else:
            y = labels[idx]
        loss = nn.functional.cross_entropy(net(x), y, weight=weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 100 == 0 or step == steps - 1:
            losses.append(round(loss.item(), 4))
    info = {"frames": len(images), "classes": classes, "steps": steps, "batch_size": batch_size, "seed": seed,
            "width": width, "image_shape": list(rgb.shape[1:3]), "loss_every_100": losses,
            "cpu_s": round(time.process_time() - c0, 1)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": net.state_dict(), **info}, out)
    out.with_suffix(".json").write_text(json.dumps(info, indent=1))
    return info


class LearnedDetector:
    """Masks of the instruction's objects predicted from RGB alone by a trained `SegmenterNet`.

    Args:
        path: the file `train_segmenter` saved.
        min_pixels: a predicted object covering fewer pixels is not detected.
    """

    def __init__(self, path, min_pixels: int = 4):
        torch, _ = _torch()
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"detector file {path} does not exist: train one with "
                              "sg_bench.wrappers.perception.segmenter.train_segmenter (benchmarks/learned_detector.py)")
        payload = torch.load(path, map_location="cpu", weights_only=False)
        self.classes: list[str] = list(payload["classes"])
        self.net = segmenter_net(len(self.classes), int(payload.get("width", 16)))
        self.net.load_state_dict(payload["state_dict"])
        self.net.eval()
        self.min_pixels = min_pixels
        self.path = str(path)
        self._torch = torch

    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) class labels and (C + 1, H, W) class probabilities of one frame."""
        with self._torch.no_grad():
            x = self._torch.as_tensor(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 127.5 - 1.0
            probs = self._torch.softmax(self.net(x)[0], 0)
        return probs.argmax(0).numpy(), probs.numpy()

    def labels(self, rgb: np.ndarray, chunk: int = 64) -> np.ndarray:
        """(N, H, W) class labels of a batch of frames (N, H, W, 3)."""
        out = []
        with self._torch.no_grad():
            for i in range(0, len(rgb), chunk):
                x = self._torch.as_tensor(np.ascontiguousarray(rgb[i:i + chunk])).permute(0, 3, 1, 2).float()
                out.append(self.net(x / 127.5 - 1.0).argmax(1).numpy())
        return np.concatenate(out) if out else np.zeros((0, *rgb.shape[1:3]), np.int64)

    def detect(self, frame: CameraFrame, entities: list[str], entity_objects: dict[str, list[str]]) -> list[Detection]:
        labels, probs = self.predict(frame.rgb)
        out = []
        for c, name in enumerate(self.classes, start=1):
            entity = next((e for e, ent in enumerate(entities) if name in entity_objects.get(ent, ())), None)
            if entity is None:
                continue
            mask = labels == c
            if mask.sum() >= self.min_pixels:
                out.append(Detection(mask, entity, float(probs[c][mask].mean()), None))
        return out


def detection_quality(detector: LearnedDetector, rgb: np.ndarray, segmentation: np.ndarray,
                      instance_names: dict[int, str], min_pixels: int = 4) -> dict[str, dict]:
    """Per object name the detector knows: recall (frames where the object covers `min_pixels` or more and a
    predicted mask matches it with IoU >= `IOU_MATCH`), precision (predicted masks that match), the mean IoU of the
    matches, and the counts; against the simulator's segmentation of the same frames."""
    truth = labels_of(segmentation, instance_names, detector.classes)
    stats = {n: {"present": 0, "predicted": 0, "matched": 0, "iou_sum": 0.0} for n in detector.classes}
    predicted = detector.labels(rgb)
    for t in range(len(rgb)):
        for c, name in enumerate(detector.classes, start=1):
            gt, pr = truth[t] == c, predicted[t] == c
            s = stats[name]
            has_gt, has_pr = gt.sum() >= min_pixels, pr.sum() >= min_pixels
            s["present"] += int(has_gt)
            s["predicted"] += int(has_pr)
            if has_gt and has_pr:
                iou = float((gt & pr).sum() / (gt | pr).sum())
                if iou >= IOU_MATCH:
                    s["matched"] += 1
                    s["iou_sum"] += iou
    out = {}
    for name, s in stats.items():
        out[name] = {"frames_present": s["present"], "frames_predicted": s["predicted"],
                     "recall": s["matched"] / s["present"] if s["present"] else None,
                     "precision": s["matched"] / s["predicted"] if s["predicted"] else None,
                     "mean_iou_matched": s["iou_sum"] / s["matched"] if s["matched"] else None}
    return out
