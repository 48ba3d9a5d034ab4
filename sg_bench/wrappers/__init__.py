"""Wrappers: SceneGraphObservation and its perception stack."""

from sg_bench.wrappers.scene_graph import SceneGraphObservation, to_graph_instance

__all__ = ["SceneGraphObservation", "to_graph_instance"]
