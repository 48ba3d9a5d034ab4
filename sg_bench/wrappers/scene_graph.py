"""SceneGraphObservation: a task-driven scene graph as memory, exposed as the observation (paper sec. 3.1).

Every step (Algorithm 1): read the camera frame, update the nodes the tracker sees (box, centroid,
appearance), zero the box of every node out of view while keeping its centroid and appearance, then detect
task-relevant objects and start a node for each detection that overlaps every tracked node by less than
``tau_m``. Entities come from the instruction once per episode.

The algorithm lives in `sg_bench.wrappers.graph_core` (no gymnasium), which the offline pass over stored
episodes (`sg_bench.data.graph_cache`) runs too; the wrapper reads the frame, runs it, and derives its mode
with `derive_mode`, the function the offline cache's loader uses.

Observation keys added (fixed size ``max_nodes``, a flat Dict so vector envs and SB3 take it):

    sg_root_crop | sg_root_embedding   whole-image appearance of the root node (box [0,1,0,1], centroid 0)
    sg_node_mask        (N,) int8       1 for a node that exists (and, with memory=False, is visible)
    sg_node_visible     (N,) int8       1 for a node seen in this frame
    sg_node_bbox        (N, 4) float32  [x_min, x_max, y_min, y_max] normalised; zeros when not visible
    sg_node_centroid    (N, 3) float32  world frame; kept while out of view
    sg_node_crop        (N, C, C, 3) uint8 | sg_node_embedding (N, D) float32   last-seen appearance
    sg_node_entity      (N,) int64      index into `entities` (-1 for an empty slot), < len(entities)
    sg_node_last_seen   (N,) int64      step the node was last seen (-1 for an empty slot)

Modes: ``memory=False`` is the Visible-Objects baseline (only nodes in view are present);
``drop=("centroid",)`` is "w/o 3D"; ``drop=("centroid", "bbox")`` is "w/o object locations".
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sg_bench.errors import ConfigError
from sg_bench.wrappers.adapters import MujocoAdapter, make_adapter
from sg_bench.wrappers.graph_core import ROOT_BBOX, SceneGraph, SceneGraphConfig, derive_mode

__all__ = ["SceneGraphObservation", "env_name", "scene_graph_for", "to_graph_instance"]


def env_name(env: gym.Env) -> str:
    return env.spec.id if env.spec else type(env.unwrapped).__name__


def scene_graph_for(adapter, config: SceneGraphConfig, env_label: str, **components) -> SceneGraph:
    """The `SceneGraph` of an adapter's camera stream: what the wrapper runs online and the offline graph cache
    runs over stored episodes (`components`: extractor, detector, tracker, encoder objects, or None)."""
    return SceneGraph(adapter.instruction, adapter.vocabulary, config, **components,
                      source=f"camera {adapter.camera!r} of {env_label}",
                      warn_each_entity=isinstance(adapter, MujocoAdapter))


class SceneGraphObservation(gym.Wrapper):
    """Turn an env with a camera into a scene-graph POMDP.

    Args:
        env: an sg_bench env (``obs_mode="rgbd"``) or any MuJoCo-backed gymnasium env.
        instruction: the task description; defaults to the sg_bench env's own.
        camera: camera to read (sg_bench: defaults to the env's first camera; third-party: required, a model
            camera or ``"free"`` / ``"free:azimuth,elevation,distance"``, see `MujocoAdapter`).
        max_nodes: node slots (detections beyond them are counted in ``info["sg_dropped"]``).
        memory: keep nodes that left the view (False: Visible-Objects baseline).
        drop: node attributes to zero, a subset of ``("centroid", "bbox")`` (the paper's ablations).
        tau_m: mask-overlap threshold below which a detection starts a new node.
        extractor: entity extractor (default `VocabularyExtractor`; `LLMExtractor` for the paper's LLM).
        detector: ``"ground_truth"`` (the default, `GroundTruthDetector`: the simulator's instance segmentation,
            `min_pixels`), ``"learned:PATH"`` (`LearnedDetector`: RGB alone) or a detector object.
        tracker: an object, or ``"auto"`` (default: `InstanceTracker` when the detector reports instance ids,
            else `ReprojectionTracker`), ``"instance"``, ``"reprojection"``.
        encoder: ``"crop"`` (default), ``"dinov2:PATH"`` (frozen DINOv2 from a local checkpoint folder) or an
            encoder object such as `DinoV2Encoder`.
        crop_size: side of stored crops.
        keep_original: keep the env's own observation keys alongside the graph (a non-Dict observation is kept
            under ``"observation"``).
        image_size: rendered size for third-party envs (default 128); an sg_bench env renders its own images,
            and a different size here is an error (set it in ``gym.make``).
        min_pixels: the default detector ignores instances covering fewer pixels.
        warn_after: warn when a named entity has not been detected in this many steps of an episode.
        edge_hold: a mask cut by the image border and smaller than this share of the frame keeps the node's
            centroid from an earlier, better view (`SceneGraphConfig.edge_hold`; 0, the default: every view
            updates).
        centroid: ``"frame"`` (default: each node's centre from the current view) or ``"fused"`` (the centre of
            the points of every view so far; `SceneGraphConfig.centroid`).
        noise: perception noise between the detector and the graph, a level of
            `sg_bench.wrappers.perception.noise.NOISE_LEVELS` (``"oracle"``, the default: none; ``"mild"``,
            ``"realistic"``, ``"harsh"``), drawn per episode from the reset seed and `noise_seed`.
        sizes: known object sizes ``{entity: (length, width, height)}`` (m), with ``centroid="fused"``: a node's
            box is completed to its object's size on the sides no view has bounded (`SceneGraphConfig.sizes`;
            an sg_bench env's own are ``env.unwrapped.object_sizes()``).

    ``self.config`` is the `SceneGraphConfig` of these settings (``from_config`` builds the wrapper from one;
    the offline graph cache takes the same object).
    """

    def __init__(self, env: gym.Env, instruction: str | None = None, *, camera: str | None = None,
                 max_nodes: int = 8, memory: bool = True, drop: tuple[str, ...] = (), tau_m: float = 0.5,
                 extractor=None, detector=None, tracker="auto", encoder="crop", crop_size: int = 32,
                 keep_original: bool = True, image_size: int | tuple[int, int] | None = None,
                 min_pixels: int = 4, warn_after: int = 50, edge_hold: float = 0.0, centroid: str = "frame",
                 noise: str = "oracle", noise_seed: int = 0, sizes=()):
        super().__init__(env)
        tracker_obj = None if isinstance(tracker, str) else tracker
        self.config = SceneGraphConfig(
            camera=camera, instruction=instruction, max_nodes=max_nodes, memory=bool(memory), drop=tuple(drop),
            tau_m=tau_m, crop_size=crop_size, min_pixels=min_pixels,
            tracker=tracker if isinstance(tracker, str) else "auto", image_size=image_size, warn_after=warn_after,
            edge_hold=edge_hold, centroid=centroid, encoder=encoder if isinstance(encoder, str) else "custom",
            noise=noise, noise_seed=noise_seed, sizes=sizes,
            detector=detector if isinstance(detector, str) else ("ground_truth" if detector is None else "custom"))
        for name, value in (("encoder", encoder), ("detector", detector)):
            if value == "custom":
                raise ConfigError(f"{name}='custom' marks a {name} object: pass the object itself")
        self.adapter = make_adapter(env, camera, instruction, image_size)
        self.instruction = self.adapter.instruction
        if self.config.camera is None and hasattr(self.adapter, "camera"):
            self.config = replace(self.config, camera=self.adapter.camera)
        self.graph = scene_graph_for(self.adapter, self.config, env_name(env), extractor=extractor,
                                     detector=None if isinstance(detector, str) else detector, tracker=tracker_obj,
                                     encoder=None if isinstance(encoder, str) else encoder)
        self.keep_original = keep_original
        self.observation_space = self._make_space()

    @classmethod
    def from_config(cls, env: gym.Env, config: SceneGraphConfig, *, keep_original: bool = True,
                    **components) -> SceneGraphObservation:
        """The wrapper with `config`'s settings (`components`: extractor, detector, tracker, encoder objects)."""
        fields = {k: getattr(config, k) for k in config.__dataclass_fields__}
        return cls(env, keep_original=keep_original, **{**fields, **components})

    # ------------------------------------------------------------- properties
    memory = property(lambda self: self.config.memory)
    drop = property(lambda self: self.config.drop)
    max_nodes = property(lambda self: self.config.max_nodes)
    tau_m = property(lambda self: self.config.tau_m)
    entities = property(lambda self: self.graph.entities)
    entity_objects = property(lambda self: self.graph.entity_objects)
    nodes = property(lambda self: self.graph.nodes)
    encoder = property(lambda self: self.graph.encoder)
    detector = property(lambda self: self.graph.detector)

    # ---------------------------------------------------------------- spaces
    def _make_space(self) -> spaces.Dict:
        graph = {k: spaces.Box(low, high, shape, dtype) for k, (shape, dtype, low, high)
                 in self.graph.array_specs().items()}
        space = self.env.observation_space
        if not self.keep_original:
            base = {}
        elif isinstance(space, spaces.Dict):
            base = dict(space.spaces)
        else:  # a flat env observation rides along under one key
            base = {"observation": space}
        clash = set(base) & set(graph)
        if clash:
            raise ConfigError(f"the env's observation already has keys {sorted(clash)}")
        return spaces.Dict({**base, **graph})

    # ------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.graph.reset(seed=seed)
        self.adapter.new_episode()
        graph, stats = self._update(obs)
        return self._observation(obs, graph), {**info, **stats}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        graph, stats = self._update(obs)
        return self._observation(obs, graph), reward, terminated, truncated, {**info, **stats}

    def _update(self, obs):
        graph, stats = self.graph.update(self.adapter.read(self.env, obs))
        if self.config.memory and not self.config.drop:  # the memory graph itself (fresh arrays every step)
            return graph, stats
        return derive_mode(graph, memory=self.config.memory, drop=self.config.drop), stats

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
