"""SceneGraphObservation: a task-driven scene graph as memory, exposed as the observation (paper sec. 3.1).

Every step (Algorithm 1): read the camera frame, update the nodes the tracker sees (box, centroid,
appearance), zero the box of every node out of view while keeping its centroid and appearance, then detect
task-relevant objects and start a node for each detection that overlaps every tracked node by less than
``tau_m``. Entities come from the instruction once per episode.

Observation keys added (fixed size ``max_nodes``, a flat Dict so vector envs and SB3 take it):

    sg_root_crop | sg_root_embedding   whole-image appearance of the root node (box [0,1,0,1], centroid 0)
    sg_node_mask        (N,) int8       1 for a node that exists (and, with memory=False, is visible)
    sg_node_visible     (N,) int8       1 for a node seen in this frame
    sg_node_bbox        (N, 4) float32  [x_min, x_max, y_min, y_max] normalised; zeros when not visible
    sg_node_centroid    (N, 3) float32  world frame; kept while out of view
    sg_node_crop        (N, C, C, 3) uint8 | sg_node_embedding (N, D) float32   last-seen appearance
    sg_node_entity      (N,) int64      index into `entities` (-1 for an empty slot)
    sg_node_last_seen   (N,) int64      step the node was last seen (-1 for an empty slot)

Modes: ``memory=False`` is the Visible-Objects baseline (only nodes in view are present);
``drop=("centroid",)`` is "w/o 3D"; ``drop=("centroid", "bbox")`` is "w/o object locations".
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sg_bench.wrappers.adapters import make_adapter
from sg_bench.wrappers.perception.detectors import Detection, GroundTruthDetector
from sg_bench.wrappers.perception.encoders import CropStore
from sg_bench.wrappers.perception.entities import VocabularyExtractor, resolve_entities
from sg_bench.wrappers.perception.geometry import mask_bbox, mask_window, robust_centroid
from sg_bench.wrappers.perception.tracking import InstanceTracker, Node, ReprojectionTracker, mask_overlap

DROPPABLE = ("centroid", "bbox")
ROOT_BBOX = np.array([0.0, 1.0, 0.0, 1.0], np.float32)


class SceneGraphObservation(gym.Wrapper):
    """Turn an env with a camera into a scene-graph POMDP.

    Args:
        env: an sg_bench env (``obs_mode="rgbd"``) or any MuJoCo-backed gymnasium env.
        instruction: the task description; defaults to the sg_bench env's own.
        camera: camera to read (sg_bench: defaults to the env's first camera; third-party: required).
        max_nodes: node slots (detections beyond them are counted in ``info["sg_dropped"]``).
        memory: keep nodes that left the view (False: Visible-Objects baseline).
        drop: node attributes to zero, a subset of ``("centroid", "bbox")`` (the paper's ablations).
        tau_m: mask-overlap threshold below which a detection starts a new node.
        extractor: entity extractor (default `VocabularyExtractor`; `LLMExtractor` for the paper's LLM).
        detector: default `GroundTruthDetector` (simulator instance segmentation).
        tracker: default `InstanceTracker` when the detector reports instance ids, else `ReprojectionTracker`.
        encoder: ``"crop"`` (default) or an encoder object such as `DinoV2Encoder`.
        crop_size: side of stored crops.
        keep_original: keep the env's own observation keys alongside the graph (a non-Dict observation is kept
            under ``"observation"``).
        image_size: rendered size for third-party envs.
    """

    def __init__(self, env: gym.Env, instruction: str | None = None, *, camera: str | None = None,
                 max_nodes: int = 8, memory: bool = True, drop: tuple[str, ...] = (), tau_m: float = 0.5,
                 extractor=None, detector=None, tracker=None, encoder="crop", crop_size: int = 32,
                 keep_original: bool = True, image_size: int | tuple[int, int] = 128):
        super().__init__(env)
        drop = tuple(drop)
        if not set(drop) <= set(DROPPABLE):
            raise ValueError(f"drop={drop!r}: only {DROPPABLE} can be dropped")
        if not 0.0 < tau_m <= 1.0:
            raise ValueError(f"tau_m={tau_m} must be in (0, 1]")
        if not 1 <= max_nodes <= 256:
            raise ValueError(f"max_nodes={max_nodes} must be in [1, 256]")
        self.adapter = make_adapter(env, camera, instruction, image_size)
        self.instruction = self.adapter.instruction
        self.max_nodes, self.memory, self.drop, self.tau_m = max_nodes, bool(memory), drop, tau_m
        self.extractor = extractor or VocabularyExtractor()
        self.detector = detector or GroundTruthDetector()
        self.tracker = tracker
        if encoder == "crop":
            encoder = CropStore(crop_size)
        elif isinstance(encoder, str):
            raise ValueError(f"encoder={encoder!r}: use 'crop' or an encoder object (e.g. DinoV2Encoder)")
        self.encoder = encoder
        self.keep_original = keep_original
        self.entities: list[str] = []
        self.entity_objects: dict[str, list[str]] = {}
        self._entities_for: str | None = None
        self.nodes: list[Node] = []
        self._t = 0
        self.observation_space = self._make_space()

    # ---------------------------------------------------------------- spaces
    def _make_space(self) -> spaces.Dict:
        n, app = self.max_nodes, self.encoder.shape
        graph: dict[str, spaces.Space] = {}
        if self.encoder.kind == "crop":
            graph["sg_root_crop"] = spaces.Box(0, 255, app, np.uint8)
            graph["sg_node_crop"] = spaces.Box(0, 255, (n, *app), np.uint8)
        else:
            graph["sg_root_embedding"] = spaces.Box(-np.inf, np.inf, app, np.float32)
            graph["sg_node_embedding"] = spaces.Box(-np.inf, np.inf, (n, *app), np.float32)
        graph["sg_node_mask"] = spaces.Box(0, 1, (n,), np.int8)
        graph["sg_node_visible"] = spaces.Box(0, 1, (n,), np.int8)
        graph["sg_node_bbox"] = spaces.Box(0.0, 1.0, (n, 4), np.float32)
        graph["sg_node_centroid"] = spaces.Box(-np.inf, np.inf, (n, 3), np.float32)
        graph["sg_node_entity"] = spaces.Box(-1, n - 1, (n,), np.int64)
        graph["sg_node_last_seen"] = spaces.Box(-1, np.iinfo(np.int64).max, (n,), np.int64)
        space = self.env.observation_space
        if not self.keep_original:
            base = {}
        elif isinstance(space, spaces.Dict):
            base = dict(space.spaces)
        else:  # a flat env observation rides along under one key
            base = {"observation": space}
        clash = set(base) & set(graph)
        if clash:
            raise ValueError(f"the env's observation already has keys {sorted(clash)}")
        return spaces.Dict({**base, **graph})

    # ------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self._entities_for != self.instruction:
            words = self.extractor.extract(self.instruction, self.adapter.vocabulary)
            self.entity_objects = resolve_entities(words, self.adapter.vocabulary)
            self.entities = [w for w in words if self.entity_objects[w]] or list(words)
            self._entities_for = self.instruction
        self.nodes, self._t = [], 0
        graph, stats = self._update(obs)
        return self._observation(obs, graph), {**info, **stats}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        graph, stats = self._update(obs)
        return self._observation(obs, graph), reward, terminated, truncated, {**info, **stats}

    # ------------------------------------------------------------ algorithm 1
    def _update(self, obs) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        frame = self.adapter.read(self.env, obs)
        detections = self.detector.detect(frame, self.entities, self.entity_objects)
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
            if j in claimed or any(mask_overlap(det.mask, m) >= self.tau_m for m in tracked_masks):
                continue
            if len(self.nodes) >= self.max_nodes:
                dropped += 1
                continue
            self.nodes.append(Node(det.entity, det.instance_id))
            seen[len(self.nodes) - 1] = det
            tracked_masks.append(det.mask)
        # Features of every node seen in this frame.
        visible = sorted(seen)
        windows = [mask_window(seen[i].mask) for i in visible]
        bboxes = [mask_bbox(seen[i].mask, w) for i, w in zip(visible, windows)]
        appearances = self.encoder.encode(frame.rgb, bboxes, [seen[i].mask for i in visible]) if visible else []
        for i, window, bbox, app in zip(visible, windows, bboxes, appearances):
            node, det = self.nodes[i], seen[i]
            centroid = robust_centroid(frame.depth, det.mask, frame.intrinsics, frame.extrinsics, frame.max_depth,
                                       window=window)
            if centroid is not None:
                node.centroid = centroid
            node.bbox, node.appearance, node.mask = bbox, app, det.mask
            node.last_seen, node.visible = self._t, True
        graph = self._graph_arrays(frame)
        return graph, {"sg_num_nodes": len(self.nodes), "sg_dropped": dropped}

    def _graph_arrays(self, frame) -> dict[str, np.ndarray]:
        n = self.max_nodes
        crop = self.encoder.kind == "crop"
        app = np.zeros((n, *self.encoder.shape), np.uint8 if crop else np.float32)
        mask = np.zeros(n, np.int8)
        vis = np.zeros(n, np.int8)
        bbox = np.zeros((n, 4), np.float32)
        cent = np.zeros((n, 3), np.float32)
        ent = np.full(n, -1, np.int64)
        last = np.full(n, -1, np.int64)
        for i, node in enumerate(self.nodes):
            if not self.memory and not node.visible:
                continue  # Visible-Objects: what is out of view does not exist
            mask[i], vis[i], ent[i], last[i] = 1, int(node.visible), node.entity, node.last_seen
            bbox[i], cent[i] = node.bbox, node.centroid
            if node.appearance is not None:
                app[i] = node.appearance
        if "bbox" in self.drop:
            bbox[:] = 0.0
        if "centroid" in self.drop:
            cent[:] = 0.0
        root = self.encoder.encode_image(frame.rgb)
        key = "crop" if crop else "embedding"
        return {f"sg_root_{key}": root, f"sg_node_{key}": app, "sg_node_mask": mask, "sg_node_visible": vis,
                "sg_node_bbox": bbox, "sg_node_centroid": cent, "sg_node_entity": ent, "sg_node_last_seen": last}

    def _observation(self, obs, graph):
        if not self.keep_original:
            return graph
        return {**obs, **graph} if isinstance(obs, dict) else {"observation": obs, **graph}

    def close(self):
        close = getattr(self.adapter, "close", None)
        if close:
            close()
        super().close()


def to_graph_instance(obs: dict[str, np.ndarray]) -> spaces.GraphInstance:
    """The graph of one observation as gymnasium's `GraphInstance`: node 0 is the root, then the present nodes
    in slot order; node features are ``[bbox(4), centroid(3), visible(1)]`` (appearance stays in the Dict);
    edges link the root to every object node (the paper's two-level tree)."""
    present = np.flatnonzero(obs["sg_node_mask"])
    root = np.concatenate([ROOT_BBOX, np.zeros(3, np.float32), [1.0]]).astype(np.float32)
    feats = [np.concatenate([obs["sg_node_bbox"][i], obs["sg_node_centroid"][i], [float(obs["sg_node_visible"][i])]])
             for i in present]
    nodes = np.stack([root, *feats]).astype(np.float32)
    links = np.array([[0, k + 1] for k in range(len(present))], dtype=np.int64).reshape(-1, 2)
    return spaces.GraphInstance(nodes=nodes, edges=None, edge_links=links)
