"""Perception noise a user can dial: what an imperfect detector and tracker do to the scene graph, seeded.

A `PerceptionNoise` sits between the detector and the graph (`SceneGraphConfig.noise` names a level of
`NOISE_LEVELS`). Per episode it draws from a generator seeded by the level's name, the wrapper's ``noise_seed``
and the episode's reset seed, so an evaluation on fixed seeds sees the same noise on every run and machine, and
the offline graph pass of a stored demo draws what the wrapper drew for it online. What it does to each frame's
detections:

- **late first detection**: each object is not detected in its first ``late`` frames in view (a per-object
  delay drawn uniformly from ``0 .. late``), as a detector that needs a closer look before it fires;
- **missed detections**: each remaining detection is dropped with probability ``miss``;
- **identity swaps**: with probability ``swap`` per frame, the identities of two detections of the frame are
  exchanged, and the exchange persists (a tracker that swapped two objects keeps them swapped);
- **partial masks**: with probability ``partial`` a detection loses a band of up to half of its box from one side;
- **box jitter**: the mask is shifted by a normal offset of ``jitter`` times its box's size per axis;

and to each node's 3-D centre when it is seen: an isotropic normal offset of ``centroid_m + centroid_rel * z``
metres (z: the centre's distance from the camera), redrawn at each view and kept while the node is out of view.

The levels (`NOISE_LEVELS`): ``oracle`` (none), ``mild``, ``realistic``, ``harsh``. ``realistic`` is set near
published figures for open-vocabulary detection and tracking, and consumer depth (docs/scene_graph.md cites them).
``LEVEL:KIND`` (``realistic:miss``) keeps one kind of a level's errors, for an ablation of what each one costs.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import numpy as np

from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception.detectors import Detection
from sg_bench.wrappers.perception.frame import CameraFrame


@dataclass(frozen=True)
class NoiseLevel:
    """One rung of the ladder: the rates and scales of each kind of perception error."""

    miss: float = 0.0
    """Probability that a detection is dropped in a frame."""
    late: int = 0
    """Most frames in view before an object's first detection (each object's delay is uniform in 0..late)."""
    swap: float = 0.0
    """Probability per frame that two of the frame's detections exchange identities (persistently)."""
    partial: float = 0.0
    """Probability that a detection's mask loses a band (up to half its box) from one side."""
    jitter: float = 0.0
    """Standard deviation of the mask's shift, as a fraction of its box's width and height."""
    centroid_m: float = 0.0
    """Standard deviation (metres, per axis) of the centre's offset at zero depth."""
    centroid_rel: float = 0.0
    """Growth of that standard deviation per metre of depth."""

    def __post_init__(self):
        for name in ("miss", "swap", "partial"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"noise {name}={getattr(self, name)} is a probability: use one in [0, 1]")
        for name in ("late", "jitter", "centroid_m", "centroid_rel"):
            if getattr(self, name) < 0:
                raise ConfigError(f"noise {name}={getattr(self, name)} must be >= 0")

    @property
    def is_oracle(self) -> bool:
        return self == NoiseLevel()


NOISE_LEVELS: dict[str, NoiseLevel] = {
    "oracle": NoiseLevel(),
    "mild": NoiseLevel(miss=0.05, late=2, swap=0.002, partial=0.1, jitter=0.03, centroid_m=0.003, centroid_rel=0.005),
    "realistic": NoiseLevel(miss=0.15, late=5, swap=0.01, partial=0.25, jitter=0.06, centroid_m=0.005,
                            centroid_rel=0.02),
    "harsh": NoiseLevel(miss=0.35, late=15, swap=0.04, partial=0.5, jitter=0.12, centroid_m=0.01, centroid_rel=0.04),
}


NOISE_KINDS: dict[str, tuple[str, ...]] = {"miss": ("miss",), "late": ("late",), "swap": ("swap",),
                                           "partial": ("partial",), "jitter": ("jitter",),
                                           "centroid": ("centroid_m", "centroid_rel")}
"""The kinds of error a level combines, each by the `NoiseLevel` fields it sets (``LEVEL:KIND`` keeps only it)."""


def noise_level(name: str) -> NoiseLevel:
    """The level called `name` (``"realistic"``), or one level's errors of some kinds only (``"realistic:miss"``,
    ``"harsh:swap+late"``: the kinds of `NOISE_KINDS` joined by ``+``, every other kind off); else a `ConfigError`
    saying what can be named."""
    if not isinstance(name, str):
        raise ConfigError(f"noise={name!r}: name a level, one of {list(NOISE_LEVELS)}")
    level, _, kinds = name.partition(":")
    if level not in NOISE_LEVELS:
        raise ConfigError(f"noise={name!r}: use one of {list(NOISE_LEVELS)}, or LEVEL:KIND to keep one kind of "
                          f"error (kinds: {'/'.join(NOISE_KINDS)})")
    if not _:
        return NOISE_LEVELS[level]
    chosen = kinds.split("+")
    unknown = [k for k in chosen if k not in NOISE_KINDS]
    if unknown or len(set(chosen)) != len(chosen):
        raise ConfigError(f"noise={name!r}: after '{level}:' name distinct kinds of error joined by '+', from "
                          f"{list(NOISE_KINDS)}")
    keep = {f for k in chosen for f in NOISE_KINDS[k]}
    full = NOISE_LEVELS[level]
    return NoiseLevel(**{f: getattr(full, f) for f in keep})


def _episode_rng(level: str, noise_seed: int, episode_seed: int | None) -> np.random.Generator:
    words = f"{level}:{noise_seed}:{-1 if episode_seed is None else episode_seed}".encode()
    return np.random.default_rng(int.from_bytes(hashlib.sha256(words).digest()[:8], "little"))


def _shift(mask: np.ndarray, dy: int, dx: int) -> np.ndarray:
    out = np.zeros_like(mask)
    h, w = mask.shape
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = mask[ys, xs]
    return out


class PerceptionNoise:
    """The noise of one level over one camera stream; `reset(seed)` at each episode, then `detections` and
    `centroid_offset` per frame.

    Args:
        level: a name of `NOISE_LEVELS`, or a `NoiseLevel` of one's own (named ``"custom"``).
        noise_seed: a seed of the noise itself, beside the episode's (another draw of the same level).
    """

    def __init__(self, level: str | NoiseLevel = "oracle", noise_seed: int = 0):
        if isinstance(level, NoiseLevel):
            self.name, self.level = "custom", level
        else:
            self.name, self.level = level, noise_level(level)
        self.noise_seed = int(noise_seed)
        self.is_oracle = self.level.is_oracle
        """No noise at all: the detections pass through untouched (decided once, not per frame)."""
        self.reset(None)

    def reset(self, seed: int | None) -> None:
        """A new episode: the generator restarts from `seed` (None: it goes on, as an unseeded env reset does)."""
        if seed is not None or not hasattr(self, "rng"):
            self.rng = _episode_rng(self.name, self.noise_seed, seed)
        self._delay: dict[tuple[int, int | None], int] = {}
        self._in_view: dict[tuple[int, int | None], int] = {}
        self._identity: dict[int, int] = {}
        """Persistent identity swaps: instance id as detected -> the id it is reported as."""

    def detections(self, detections: list[Detection], frame: CameraFrame) -> list[Detection]:
        """The detections an imperfect detector and tracker would report for this frame."""
        if self.is_oracle:
            return detections
        lv, rng = self.level, self.rng
        out = []
        for det in detections:
            key = (det.entity, det.instance_id)
            if key not in self._delay:
                self._delay[key] = int(rng.integers(0, lv.late + 1)) if lv.late else 0
            self._in_view[key] = self._in_view.get(key, 0) + 1
            if self._in_view[key] <= self._delay[key] or rng.random() < lv.miss:
                continue
            out.append(Detection(self._deform(det.mask), det.entity, det.score,
                                 self._identity.get(det.instance_id, det.instance_id)
                                 if det.instance_id is not None else None))
        out = [d for d in out if d.mask.any()]
        if len(out) >= 2 and rng.random() < lv.swap:
            i, j = rng.choice(len(out), 2, replace=False)
            a, b = out[i], out[j]
            if a.instance_id is not None and b.instance_id is not None:
                self._swap_ids(a.instance_id, b.instance_id)
            out[i] = Detection(a.mask, a.entity, a.score, b.instance_id)
            out[j] = Detection(b.mask, b.entity, b.score, a.instance_id)
        return out

    def _swap_ids(self, a: int, b: int) -> None:
        inverse = {v: k for k, v in self._identity.items()}
        src_a, src_b = inverse.get(a, a), inverse.get(b, b)
        self._identity[src_a], self._identity[src_b] = b, a

    def _deform(self, mask: np.ndarray) -> np.ndarray:
        lv, rng = self.level, self.rng
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            return mask
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        if lv.partial and rng.random() < lv.partial:
            mask = mask.copy()
            side, frac = int(rng.integers(4)), float(rng.uniform(0.0, 0.5))
            cut_y, cut_x = int(round(frac * (y1 - y0))), int(round(frac * (x1 - x0)))
            if side == 0:
                mask[y0:y0 + cut_y] = False
            elif side == 1:
                mask[y1 - cut_y:y1] = False
            elif side == 2:
                mask[:, x0:x0 + cut_x] = False
            else:
                mask[:, x1 - cut_x:x1] = False
        if lv.jitter:
            dy = int(round(rng.normal(0.0, lv.jitter * (y1 - y0))))
            dx = int(round(rng.normal(0.0, lv.jitter * (x1 - x0))))
            if dy or dx:
                mask = _shift(mask, dy, dx)
        return mask

    def centroid_offset(self, centroid: np.ndarray, frame: CameraFrame) -> np.ndarray:
        """(3,) a normal offset for a centre seen in this frame, growing with its distance from the camera."""
        lv = self.level
        if lv.centroid_m == 0 and lv.centroid_rel == 0:
            return np.zeros(3, np.float32)
        camera = np.asarray(frame.extrinsics, np.float64)[:3, 3]  # world-from-camera: the camera's position
        z = float(np.linalg.norm(np.asarray(centroid, np.float64) - camera))
        return self.rng.normal(0.0, lv.centroid_m + lv.centroid_rel * z, 3).astype(np.float32)

    def describe(self) -> dict:
        """The level's name, seed and rates, as a results row records them."""
        return {"noise": self.name, "noise_seed": self.noise_seed, **asdict(self.level)}
