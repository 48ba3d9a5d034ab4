"""The scene graph's per-step algorithm (paper Algorithm 1) without gymnasium: one code path for the online
wrapper (`SceneGraphObservation`) and the offline pass over stored episodes (`sg_bench.data.graph_cache`).

`SceneGraphConfig` holds every setting as plain values (a frozen dataclass, hashed to key the offline cache);
`SceneGraph` holds the entities and nodes of one camera stream and turns each `CameraFrame` into the arrays
of the *memory* graph (every node ever seen, with its visibility flag); `derive_mode` derives the paper's
modes from those arrays (Visible-Objects, w/o 3D, w/o locations), for one step or a whole episode.

Arrays (N = ``max_nodes``; an episode adds a leading time axis T):

    sg_root_crop (C, C, 3) uint8 | sg_root_embedding (D,) float32   whole-image appearance of the root node
    sg_node_mask        (N,) int8       1 for a node that exists (and, with memory=False, is visible)
    sg_node_visible     (N,) int8       1 for a node seen in this frame
    sg_node_bbox        (N, 4) float32  [x_min, x_max, y_min, y_max] normalised; zeros when not visible
    sg_node_centroid    (N, 3) float32  world frame; kept while out of view (`SceneGraphConfig.centroid`)
    sg_node_crop        (N, C, C, 3) uint8 | sg_node_embedding (N, D) float32   last-seen appearance
    sg_node_entity      (N,) int64      index into `entities` (-1 for an empty slot)
    sg_node_last_seen   (N,) int64      step the node was last seen (-1 for an empty slot)
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception import fusion
from sg_bench.wrappers.perception.detectors import Detection, GroundTruthDetector
from sg_bench.wrappers.perception.encoders import CropStore
from sg_bench.wrappers.perception.entities import VocabularyExtractor, resolve_entities
from sg_bench.wrappers.perception.frame import CameraFrame
from sg_bench.wrappers.perception.fusion import FusedCentres
from sg_bench.wrappers.perception.geometry import mask_bbox, mask_window, robust_centroid, touches_border
from sg_bench.wrappers.perception.noise import PerceptionNoise, noise_level
from sg_bench.wrappers.perception.tracking import InstanceTracker, Node, ReprojectionTracker, mask_overlap

CENTROIDS = ("frame", "fused")
"""The node centre estimators of `SceneGraphConfig.centroid`."""
DROPPABLE = ("centroid", "bbox")
EDGE_HOLD_SHIFT_M = 0.10
"""`SceneGraphConfig.edge_hold` keeps a node's centroid through a small cut view only when that view's centroid lies
within this many metres of it: an edge's bias is at most about an object's size, a larger shift is the object moving
(a held object seen in part)."""
STAGES = ("detect", "associate", "features", "assemble")
"""The timed stages of `SceneGraph.update` (``SceneGraph.step_s``)."""
TRACKERS = ("auto", "instance", "reprojection")
ROOT_BBOX = np.array([0.0, 1.0, 0.0, 1.0], np.float32)
GRAPH_KEYS = ("sg_node_mask", "sg_node_visible", "sg_node_bbox", "sg_node_centroid", "sg_node_entity",
              "sg_node_last_seen")
"""The keys every graph has besides the appearance keys (``sg_root_*``, ``sg_node_crop``/``_embedding``)."""


@dataclass(frozen=True)
class SceneGraphConfig:
    """Every setting of the scene graph, as plain values (what the offline cache is keyed by).

    The perception components are the defaults: the instruction's entities from `VocabularyExtractor`, the
    simulator's segmentation (`GroundTruthDetector`) and crop appearance (`CropStore`). The wrapper takes other
    component objects as well (an LLM extractor, Grounding DINO, DINOv2); those do not go through a config.
    """

    camera: str | None = None
    """Camera to read (sg_bench: the env's first camera when None; third-party envs: required)."""
    instruction: str | None = None
    """The task description; None: the sg_bench env's own."""
    max_nodes: int = 8
    """Node slots; detections beyond them are counted in ``info["sg_dropped"]``."""
    memory: bool = True
    """Keep nodes that left the view (False: the Visible-Objects baseline). Derived at load, not cached."""
    drop: tuple[str, ...] = ()
    """Node attributes zeroed, a subset of ``("centroid", "bbox")`` (the paper's ablations). Derived at load."""
    tau_m: float = 0.5
    """Mask-overlap threshold below which a detection starts a new node."""
    crop_size: int = 32
    """Side of the stored appearance crops."""
    encoder: str = "crop"
    """Node appearance: ``"crop"`` (the crops, for an encoder learned end to end) or ``"dinov2:PATH"`` (frozen
    DINOv2 features from the local ``transformers`` checkpoint at PATH: the paper tier's). ``"custom"`` marks an
    encoder object given to the wrapper (it cannot be rebuilt from the config, so the offline cache refuses it)."""
    min_pixels: int = 4
    """The detector ignores instances covering fewer pixels."""
    tracker: str = "auto"
    """``"instance"`` (the detector's instance ids), ``"reprojection"``, or ``"auto"`` (instance ids when the
    detector reports them)."""
    image_size: int | tuple[int, int] | None = None
    """Rendered size for third-party envs (default 128); an sg_bench env renders its own images."""
    warn_after: int = 50
    """Warn when an entity named by the instruction has not been detected in this many steps of an episode."""
    edge_hold: float = 0.0
    """A node's mask that touches the image border and covers less than this share of the frame does not move the
    node's centroid when an earlier view gave it one from an uncut (or larger) mask and the cut view's centroid
    lies within `EDGE_HOLD_SHIFT_M` of it: the visible part of an object cut by the frame's edge has its surface
    centroid off the object's centre (``benchmarks/centroid_audit.py``: most centroid faults of the quick tier's
    graph policies), and memory would keep that error. A cut view of a large mask (an object near the camera), one
    that moved further (a held object) and a node that has only cut views still update.
    0 (the default, and the committed tiers' recipe): every view updates (``benchmarks/edge_hold.py`` measures
    the trade)."""
    centroid: str = "frame"
    """How a node's 3-D centre is estimated. ``"frame"`` (the default, the committed tiers' recipe): from the
    current view alone (`robust_centroid`: the mean of the mask's surface points, a compact object's pushed along
    the viewing ray by 0.7 of its apparent radius); kept while out of view. ``"fused"``: the centre of the box of
    the surface points of every view of the node so far (`sg_bench.wrappers.perception.fusion`), which converges
    on a large object's centre as more of it is seen, leaves a flat object on its surface, and starts again when
    the views say the object moved (``benchmarks/centroid_fusion.py`` measures both)."""
    sizes: tuple[tuple[str, float, float, float], ...] = ()
    """Known object sizes for ``centroid="fused"``: ``(entity, length, width, height)`` each (metres; length and
    width of the object's upright box in plan, in either order), or a mapping ``{entity: (length, width,
    height)}``, as a robot knows its fixtures from their models. A node of such an entity has its box completed
    to that size on the sides no view bounded (`FusedCentres.completed`): what stays out of every view of a large
    object (a shelf's top above the frame). Empty (the default): none is known."""

    detector: str = "ground_truth"
    """Who finds the objects: ``"ground_truth"`` (the simulator's instance segmentation, `GroundTruthDetector`)
    or ``"learned:PATH"`` (`LearnedDetector`: a segmentation network from RGB alone, saved by
    `sg_bench.wrappers.perception.segmenter.train_segmenter`). ``"custom"`` marks a detector object given to the
    wrapper (the offline cache refuses it: it cannot be rebuilt from the config)."""
    noise: str = "oracle"
    """Perception noise between the detector and the graph (`sg_bench.wrappers.perception.noise`): a level of
    ``NOISE_LEVELS`` (``"oracle"``, the default: none; ``"mild"``, ``"realistic"``, ``"harsh"``), seeded per
    episode by its reset seed."""
    noise_seed: int = 0
    """A seed of the noise beside the episode's (another draw of the same level)."""

    def __post_init__(self):
        object.__setattr__(self, "drop", tuple(self.drop))
        object.__setattr__(self, "sizes", _known_sizes(self.sizes))
        if self.sizes and self.centroid != "fused":
            raise ConfigError(f"sizes complete the fused node centres; centroid={self.centroid!r} does not use "
                              "them: set centroid='fused' or leave sizes empty")
        if isinstance(self.image_size, list):
            object.__setattr__(self, "image_size", tuple(self.image_size))
        if not set(self.drop) <= set(DROPPABLE):
            raise ConfigError(f"drop={self.drop!r}: only {DROPPABLE} can be dropped")
        if not 0.0 < self.tau_m <= 1.0:
            raise ConfigError(f"tau_m={self.tau_m} must be in (0, 1]")
        if not 1 <= self.max_nodes <= 256:
            raise ConfigError(f"max_nodes={self.max_nodes} must be in [1, 256]")
        if not 8 <= self.crop_size <= 224:
            raise ConfigError(f"crop_size={self.crop_size} must be within [8, 224]")
        if self.min_pixels < 1:
            raise ConfigError(f"min_pixels={self.min_pixels} must be at least 1")
        self._check_components()
        if self.warn_after < 1:
            raise ConfigError(f"warn_after={self.warn_after} must be at least 1 step")
        if not 0.0 <= self.edge_hold < 1.0:
            raise ConfigError(f"edge_hold={self.edge_hold} is a share of the frame's pixels: use one in [0, 1) "
                              f"(0: every view updates the centroid)")
        if self.centroid not in CENTROIDS:
            raise ConfigError(f"centroid={self.centroid!r}: choose one of {CENTROIDS} ('frame': the current view's "
                              f"centroid, 'fused': the centre of every view's points so far)")
        if self.centroid == "fused" and self.edge_hold > 0:
            raise ConfigError(f"edge_hold={self.edge_hold} holds a frame centroid through cut views; "
                              "centroid='fused' adds a cut view's points to the others instead: use edge_hold=0 "
                              "with it")

    def _check_components(self) -> None:
        """The perception components the config names: encoder, tracker, detector and noise."""
        if not (self.encoder in ("crop", "custom") or (self.encoder.startswith("dinov2:") and len(self.encoder) > 7)):
            raise ConfigError(f"encoder={self.encoder!r}: use 'crop' or 'dinov2:PATH' (a local DINOv2 checkpoint)")
        if self.tracker not in TRACKERS:
            raise ConfigError(f"tracker={self.tracker!r}: choose one of {TRACKERS}")
        if not (self.detector in ("ground_truth", "custom") or learned_detector_path(self.detector) is not None):
            raise ConfigError(f"detector={self.detector!r}: use 'ground_truth' or 'learned:PATH' (a file saved by "
                              "train_segmenter)")
        noise_level(self.noise)  # a ConfigError naming the levels and kinds
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int) or self.noise_seed < 0:
            raise ConfigError(f"noise_seed={self.noise_seed!r} must be a non-negative int")

    def memory_graph_fields(self) -> dict[str, Any]:
        """The fields that decide the stored memory graph (all but the modes and the warning)."""
        out = asdict(self)
        for derived in ("memory", "drop", "warn_after"):
            out.pop(derived)
        for late, default in (("encoder", "crop"), ("edge_hold", 0.0), ("centroid", "frame"), ("noise", "oracle"),
                              ("noise_seed", 0), ("detector", "ground_truth"), ("sizes", ())):
            if out[late] == default:  # the default before the field existed: caches built then keep their key
                out.pop(late)
        if out.get("centroid") == "fused":
            out["fusion_version"] = fusion.VERSION  # what the estimator reports changes with it
        if out.get("detector") == "custom":
            raise ConfigError("a graph built with a detector object has no reproducible config: the offline cache "
                              "needs detector='ground_truth' or 'learned:PATH'")
        if out.get("encoder") == "custom":
            raise ConfigError("a graph built with an encoder object has no reproducible config: the offline cache "
                              "needs encoder='crop' or 'dinov2:PATH'")
        return out


def _known_sizes(sizes) -> tuple[tuple[str, float, float, float], ...]:
    """`SceneGraphConfig.sizes` as sorted ``(entity, length, width, height)`` tuples, checked."""
    rows = sizes.items() if isinstance(sizes, dict) else [(row[0], row[1:]) for row in sizes]
    out = []
    for row in rows:
        name, dims = row
        dims = () if isinstance(dims, (str, bytes)) or not hasattr(dims, "__len__") else tuple(dims)
        if not isinstance(name, str) or len(dims) != 3 or not all(
                isinstance(d, (int, float, np.integer, np.floating)) and not isinstance(d, (bool, np.bool_))
                and np.isfinite(d) and d > 0 for d in dims):
            raise ConfigError(f"sizes: {name!r}: {dims!r} should be an entity name and three positive sizes in "
                              "metres (length, width, height), e.g. sizes={'microwave': (0.48, 0.56, 0.52)}")
        out.append((name, *(float(d) for d in dims)))
    names = [row[0] for row in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"sizes: an entity is given twice in {sorted(names)}: give one size per entity")
    return tuple(sorted(out))


LEARNED = "learned:"


def learned_detector_path(detector: str) -> str | None:
    """The file of a ``"learned:PATH"`` detector spec (None for any other spec)."""
    return detector[len(LEARNED):] if detector.startswith(LEARNED) and len(detector) > len(LEARNED) else None


def make_detector(config: SceneGraphConfig):
    """The detector `config.detector` names (`GroundTruthDetector`, or `LearnedDetector` from its file)."""
    if config.detector == "ground_truth":
        return GroundTruthDetector(config.min_pixels)
    if (path := learned_detector_path(config.detector)) is not None:
        from sg_bench.wrappers.perception.segmenter import LearnedDetector  # torch

        return LearnedDetector(path, config.min_pixels)
    raise ConfigError("detector='custom' names a detector object given to the wrapper: pass it again "
                      "(an offline graph pass needs detector='ground_truth' or 'learned:PATH')")


def make_encoder(config: SceneGraphConfig):
    """The appearance encoder `config.encoder` names (`CropStore`, or `DinoV2Encoder` from a local checkpoint)."""
    if config.encoder == "crop":
        return CropStore(config.crop_size)
    if config.encoder.startswith("dinov2:"):
        from sg_bench.wrappers.perception.encoders import DinoV2Encoder  # torch and transformers

        return DinoV2Encoder(config.encoder[len("dinov2:"):])
    raise ConfigError(f"encoder={config.encoder!r} names an encoder object given to the wrapper: pass it again "
                      "(an offline graph pass needs encoder='crop' or 'dinov2:PATH')")


def derive_mode(arrays: dict[str, np.ndarray], *, memory: bool = True,
                drop: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """A mode of the memory graph: ``memory=False`` empties the slots of nodes not visible (Visible-Objects);
    `drop` zeroes attributes (``("centroid",)``: w/o 3D, ``("centroid", "bbox")``: w/o locations).

    `arrays` are a memory graph's, for one step (N, ...) or an episode (T, N, ...); returns new arrays (keys
    the graph does not have, such as the env's own observation, pass through unchanged)."""
    drop = tuple(drop)
    if not set(drop) <= set(DROPPABLE):
        raise ConfigError(f"drop={drop!r}: only {DROPPABLE} can be dropped")
    out = dict(arrays)
    gone = None if memory else arrays["sg_node_visible"] == 0
    for key in ("sg_node_mask", "sg_node_visible", "sg_node_bbox", "sg_node_centroid", "sg_node_crop",
                "sg_node_embedding", "sg_node_entity", "sg_node_last_seen"):
        if key not in arrays:
            continue
        value = np.array(arrays[key], copy=True)
        if gone is not None:  # Visible-Objects: what is out of view does not exist
            empty = -1 if key in ("sg_node_entity", "sg_node_last_seen") else 0
            value[gone] = empty
        if key.removeprefix("sg_node_") in drop:
            value[...] = 0
        out[key] = value
    return out


class SceneGraph:
    """Entities and nodes of one camera stream; `update` runs Algorithm 1 on one frame.

    Args:
        instruction: the task description the entities come from (once, at construction).
        vocabulary: object name -> synonyms (the env's; for third-party envs the words of body names).
        config: the settings (the modes in it are not applied here: `update` returns the memory graph).
        extractor, detector, tracker, encoder: component objects overriding the config's defaults.
        source: what the frames are, for messages (e.g. "camera 'free' of Reacher-v5").
        warn_each_entity: warn when any named entity goes undetected for ``config.warn_after`` steps (True:
            third-party scenes, where every named body is in the scene), or only when none is detected (False:
            sg_bench tasks park objects out of the scene by design, such as FeedAnimals' other animal).
    """

    def __init__(self, instruction: str, vocabulary: dict[str, tuple[str, ...]], config: SceneGraphConfig, *,
                 extractor=None, detector=None, tracker=None, encoder=None, source: str = "the camera",
                 warn_each_entity: bool = True):
        self.config, self.source, self.warn_each_entity = config, source, warn_each_entity
        self.instruction = instruction
        self.extractor = extractor or VocabularyExtractor()
        self.detector = detector or make_detector(config)
        if tracker is None and config.tracker != "auto":
            tracker = InstanceTracker() if config.tracker == "instance" else ReprojectionTracker()
        self.tracker = tracker
        self.encoder = encoder or make_encoder(config)
        self.noise = PerceptionNoise(config.noise, config.noise_seed)
        t0 = time.perf_counter()
        words = self.extractor.extract(instruction, vocabulary)
        self.entity_objects: dict[str, list[str]] = resolve_entities(words, vocabulary)
        self.entities: list[str] = [w for w in words if self.entity_objects[w]] or list(words)
        if not any(self.entity_objects.values()):
            warnings.warn(self.no_entity_message(vocabulary), stacklevel=3)
        self.extraction_s = time.perf_counter() - t0
        """Seconds entity extraction took (once per task, at construction)."""
        self.step_s: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        """Seconds each stage of the last `update` took: detect, associate (tracking and new nodes), features
        (appearance and centroids of the nodes seen), assemble (the output arrays)."""
        self.appearance_key = "crop" if self.encoder.kind == "crop" else "embedding"
        self._sizes = {name: dims for name, *dims in self.config.sizes}
        self._specs = None
        self.reset()

    def no_entity_message(self, vocabulary: dict[str, tuple[str, ...]]) -> str:
        """What to say when the instruction names none of the env's objects (the graph will hold no node)."""
        names = sorted(vocabulary)
        shown = ", ".join(names[:30]) + (f" and {len(names) - 30} more" if len(names) > 30 else "")
        return (f"the instruction {self.instruction!r} names none of the objects of {self.source} ({shown}); the "
                "scene graph will hold no node: give an instruction that names one of them")

    @property
    def has_entities(self) -> bool:
        """Whether some entity of the instruction resolves to an object of the env."""
        return any(self.entity_objects.values())

    # ------------------------------------------------------------------ arrays
    def array_specs(self) -> dict[str, tuple[tuple[int, ...], np.dtype, float, float]]:
        """key -> (shape, dtype, low, high) of every array `update` returns (the wrapper's space)."""
        n, app = self.config.max_nodes, tuple(self.encoder.shape)
        crop = self.appearance_key == "crop"
        low, high, dtype = (0, 255, np.uint8) if crop else (-np.inf, np.inf, np.float32)
        big = np.iinfo(np.int64).max
        return {
            f"sg_root_{self.appearance_key}": (app, np.dtype(dtype), low, high),
            f"sg_node_{self.appearance_key}": ((n, *app), np.dtype(dtype), low, high),
            "sg_node_mask": ((n,), np.dtype(np.int8), 0, 1),
            "sg_node_visible": ((n,), np.dtype(np.int8), 0, 1),
            "sg_node_bbox": ((n, 4), np.dtype(np.float32), 0.0, 1.0),
            "sg_node_centroid": ((n, 3), np.dtype(np.float32), -np.inf, np.inf),
            "sg_node_entity": ((n,), np.dtype(np.int64), -1, len(self.entities) - 1),
            "sg_node_last_seen": ((n,), np.dtype(np.int64), -1, big),
        }

    # --------------------------------------------------------------- episodes
    def reset(self, seed: int | None = None) -> None:
        """Forget every node: the next `update` is step 0 of a new episode (`seed`: the episode's reset seed,
        which seeds the perception noise)."""
        if hasattr(self, "noise"):
            self.noise.reset(seed)
        self.nodes: list[Node] = []
        self.fused = FusedCentres(self.config.max_nodes) if self.config.centroid == "fused" else None
        """The fused points of every node (``centroid="fused"``), else None."""
        self.t = -1
        self._detected: set[int] = set()
        self._warned = False

    def update(self, frame: CameraFrame) -> tuple[dict[str, np.ndarray], dict[str, int]]:
        """Algorithm 1 on the next frame; returns the memory graph's arrays and ``{"sg_num_nodes",
        "sg_dropped"}``."""
        self.t += 1
        t0 = time.perf_counter()
        detections = self.noise.detections(self.detector.detect(frame, self.entities, self.entity_objects), frame)
        t1 = time.perf_counter()
        tracker = self.tracker or (InstanceTracker() if all(d.instance_id is not None for d in detections)
                                   else ReprojectionTracker())
        assigned = tracker.assign(self.nodes, detections, frame)
        seen: dict[int, Detection] = {i: detections[j] for i, j in assigned.items()}
        for i, node in enumerate(self.nodes):
            node.visible = i in seen
            if not node.visible:
                node.bbox = np.zeros(4, np.float32)  # out of view: no box, centroid and appearance kept
        # New nodes: detections whose mask overlaps every tracked node's mask by less than tau_m.
        tracked_masks = [d.mask for d in seen.values()]
        dropped = 0
        claimed = set(assigned.values())
        for j, det in enumerate(detections):
            if j in claimed or any(mask_overlap(det.mask, m) >= self.config.tau_m for m in tracked_masks):
                continue
            if len(self.nodes) >= self.config.max_nodes:
                dropped += 1
                continue
            self.nodes.append(Node(det.entity, det.instance_id))
            seen[len(self.nodes) - 1] = det
            if self.fused is not None and self.entities[det.entity] in self._sizes:
                self.fused.sizes[len(self.nodes) - 1] = self._sizes[self.entities[det.entity]]
            tracked_masks.append(det.mask)
        # Features of every node seen in this frame.
        t2 = time.perf_counter()
        visible = sorted(seen)
        windows = [mask_window(seen[i].mask) for i in visible]
        bboxes = [mask_bbox(seen[i].mask, w) for i, w in zip(visible, windows, strict=True)]
        appearances = self.encoder.encode(frame.rgb, bboxes, [seen[i].mask for i in visible]) if visible else []
        for i, window, bbox, app in zip(visible, windows, bboxes, appearances, strict=True):
            node, det = self.nodes[i], seen[i]
            if self.fused is None:
                self._frame_centroid(node, det.mask, window, frame)
            node.bbox, node.appearance, node.mask = bbox, app, det.mask
            node.last_seen, node.visible = self.t, True
        if self.fused is not None and visible:
            self._fuse(frame, [(i, seen[i].mask, window) for i, window in zip(visible, windows, strict=True)])
        if not self.noise.is_oracle:
            for i in visible:
                self.nodes[i].centroid_offset = self.noise.centroid_offset(self.nodes[i].centroid, frame)
        self._detected.update(d.entity for d in detections)
        self._warn_undetected(frame)
        t3 = time.perf_counter()
        arrays = self._arrays(frame)
        self.step_s = {"detect": t1 - t0, "associate": t2 - t1, "features": t3 - t2,
                       "assemble": time.perf_counter() - t3}
        return arrays, {"sg_num_nodes": len(self.nodes), "sg_dropped": dropped}

    def _frame_centroid(self, node: Node, mask: np.ndarray, window: tuple[int, int, int, int],
                        frame: CameraFrame) -> None:
        """``centroid="frame"``: the view's own centroid (held through a small cut view with `edge_hold`)."""
        small_cut = (self.config.edge_hold > 0 and touches_border(mask, window)
                     and mask.sum() < self.config.edge_hold * mask.size)
        centroid = robust_centroid(frame.depth, mask, frame.intrinsics, frame.extrinsics, frame.max_depth,
                                   window=window)
        keep = (small_cut and node.centroid_trusted and centroid is not None
                and float(np.linalg.norm(centroid - node.centroid)) < EDGE_HOLD_SHIFT_M)
        if centroid is not None and not keep:  # a small view cut by the edge, near the old centroid, keeps it
            node.centroid, node.centroid_trusted = centroid, not small_cut

    def _fuse(self, frame: CameraFrame, seen: list[tuple[int, np.ndarray, tuple[int, int, int, int]]]) -> None:
        """``centroid="fused"``: add the views of the nodes `seen` ((index, mask, window) each) to their points and
        report their centres. A view with too few interior points to fuse (a sliver, a far object) gives its own
        centroid when the node has no points yet, or when that centroid lies far outside their box
        (`FusedCentres.holds`: the object moved, the points are dropped)."""
        added = self.fused.update(frame.depth, frame.intrinsics, frame.extrinsics, frame.max_depth, seen)
        centres = dict(zip(added.tolist(), self.fused.reported(added), strict=True))
        for i, mask, window in seen:
            node = self.nodes[i]
            if i in centres:
                node.centroid = centres[i]
                continue
            centroid = robust_centroid(frame.depth, mask, frame.intrinsics, frame.extrinsics, frame.max_depth,
                                       window=window)
            if centroid is None:
                continue
            if self.fused.centre(i) is None:
                node.centroid = centroid
            elif not self.fused.holds(i, centroid, cut=touches_border(mask, window)):
                self.fused.forget([i])
                node.centroid = centroid

    @property
    def undetected_entities(self) -> list[str]:
        """The instruction's entities no frame since the reset has detected."""
        return [e for k, e in enumerate(self.entities) if k not in self._detected]

    def _warn_undetected(self, frame: CameraFrame) -> None:
        if self._warned or self.t + 1 < self.config.warn_after:
            return
        self._warned = True
        missing = self.undetected_entities
        if missing and (self.warn_each_entity or len(missing) == len(self.entities)):
            h, w = frame.rgb.shape[:2]
            warnings.warn(
                f"scene graph: {missing} (named by the instruction) not detected in the first "
                f"{self.config.warn_after} steps from {self.source} ({w}x{h} px; the detector needs "
                f"{getattr(self.detector, 'min_pixels', '?')} px of an object): aim the camera closer "
                "(camera='free' fits the scene, or 'free:azimuth,elevation,distance'), render larger "
                "(image_size=...), or check that the instruction names objects of this env",
                RuntimeWarning, stacklevel=3)

    def _arrays(self, frame: CameraFrame) -> dict[str, np.ndarray]:
        if self._specs is None:
            self._specs = self.array_specs()
        out = {k: np.zeros(shape, dtype) for k, (shape, dtype, _, _) in self._specs.items()}
        out["sg_node_entity"][:] = -1
        out["sg_node_last_seen"][:] = -1
        app = out[f"sg_node_{self.appearance_key}"]
        nodes, n = self.nodes, len(self.nodes)
        if n:
            out["sg_node_mask"][:n] = 1
            out["sg_node_visible"][:n] = [node.visible for node in nodes]
            out["sg_node_entity"][:n] = [node.entity for node in nodes]
            out["sg_node_last_seen"][:n] = [node.last_seen for node in nodes]
            out["sg_node_bbox"][:n] = [node.bbox for node in nodes]
            out["sg_node_centroid"][:n] = [node.centroid + node.centroid_offset for node in nodes]
        for i, node in enumerate(nodes):
            if node.appearance is not None:
                app[i] = node.appearance
        out[f"sg_root_{self.appearance_key}"] = np.asarray(self.encoder.encode_image(frame.rgb),
                                                           dtype=app.dtype)
        return out
