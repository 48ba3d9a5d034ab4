"""Wrappers: SceneGraphObservation, its per-step core (no gymnasium) and its perception stack."""

from sg_bench.wrappers.graph_core import SceneGraph, SceneGraphConfig, derive_mode
from sg_bench.wrappers.scene_graph import SceneGraphObservation, to_graph_instance

__all__ = ["SceneGraph", "SceneGraphConfig", "SceneGraphObservation", "derive_mode", "to_graph_instance"]
