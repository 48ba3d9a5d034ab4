"""Failure attribution of an evaluation episode: perception or policy (the paper's failure analysis).

`PerceptionAudit` is a `run_episode` hook (``on_reset``, ``on_step``) for a policy behind `SceneGraphObservation`.
After the reset and after every step it checks the scene graph against the simulator:

- **never detected**: an entity the instruction names whose object filled at least `SEEN_FRACTION` of some frame
  (by the simulator's segmentation), yet that no frame of the episode detected (an entity whose object never
  showed up in the camera is absent or unseen, not missed);
- **identity swap**: a visible node whose mask lies, by majority, on another simulator object than the one the
  node was first built from (the simulator's instance ids from the segmentation);
- **centroid error**: a visible node of a *compact* object (every geom of it within `COMPACT_RADIUS` of its
  centre of mass) whose world-frame centroid is more than `CENTROID_TOLERANCE` from that centre, on more than
  `CENTROID_ERROR_SHARE` of the steps the object was visible (a few steps of a partial view at the image edge
  happen with exact depth too: 3 of 49 for FeedAnimals' chicken in an expert episode).

With ``record_nodes=True`` the audit also keeps a `NodeRecord` for every visible node of a compact object on every
step (``node_records``: the error, whether the node's mask touches the image border, its pixels, whether the gripper
held the object): the per-step evidence behind the counts, for diagnostics such as ``benchmarks/centroid_audit.py``.

The audit also sums the time of each stage of the graph's update (detect, associate, features, assemble: the
paper's runtime breakdown) for the row's ``perception_stage_ms``.

A failed episode is blamed on ``"perception"`` when any of these happened (the row keeps which, and how often),
otherwise on ``"policy"``; a successful one gets ``None``. A policy with no perception stage (``rgb``, ``ptp``,
``oracle_state``, the experts) has nothing to audit: its failures are ``"policy"``.

`GraspProbe`, a hook for every policy, says what a failure did with the task objects: which objects the gripper
held, in the order first held (``grasped``), how close its grip point came to each object's centre of mass
(``closest_m``), and the episode's draw (``episode_info``: FeedAnimals' animal, CleanTable's toy count). An empty
``grasped`` on a failed episode means the policy never took hold of anything; FeedAnimals' first grasp against
its animal says whether it chose the right fruit.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from sg_bench.wrappers.perception.geometry import touches_border

CENTROID_TOLERANCE = 0.05
"""Metres between a compact object's graph centroid and its true centre that count as a perception error."""
COMPACT_RADIUS = 0.10
"""An object is compact when all of its geoms' bounding spheres lie within this many metres of its centre of mass
(the tabletop toys and animals; not the bowl, the cabinet or the shelf)."""
CENTROID_ERROR_SHARE = 0.1
"""Share of an object's visible steps with a centroid error that makes it a perception fault."""
SEEN_FRACTION = 0.005
"""Share of a frame's pixels an object must cover for a detector to be expected to find it."""


class NodeRecord(NamedTuple):
    """One visible node of a compact object on one step (`PerceptionAudit` with ``record_nodes=True``)."""

    object: str
    error_m: float
    at_border: bool
    """The node's mask touches the image border: a partial view of an object cut by the frame's edge."""
    pixels: int
    held: bool


def find_graph_wrapper(env):
    """The `SceneGraphObservation` in `env`'s wrapper stack, or None."""
    from sg_bench.wrappers.scene_graph import SceneGraphObservation

    while env is not None:
        if isinstance(env, SceneGraphObservation):
            return env
        env = getattr(env, "env", None)
    return None


class PerceptionAudit:
    """Hooks that audit the scene graph of every step against the simulator; `result(success)` gives the row's
    ``failure`` (None / "perception" / "policy") and ``perception_errors``."""

    def __init__(self, env, record_nodes: bool = False):
        self.wrapper = find_graph_wrapper(env)
        self.base = env.unwrapped
        self.record_nodes = record_nodes
        self.node_records: list[NodeRecord] = []

    # -------------------------------------------------------------- hooks
    def on_reset(self, obs, info) -> None:
        self.stage_s = {}
        self.first_object: dict[int, int] = {}
        self.swaps = 0
        self.centroid_errors: dict[str, int] = {}
        self.visible_steps: dict[str, int] = {}
        self.worst: dict[str, float] = {}
        self.in_frame: set[str] = set()
        self.node_records = []
        if self.wrapper is None:
            return
        self._compact = self._compact_objects()
        self._audit(obs)

    def on_step(self, step) -> None:
        if self.wrapper is not None:
            for k, v in self.wrapper.graph.step_s.items():
                self.stage_s[k] = self.stage_s.get(k, 0.0) + v
            self._audit(step.next_obs)

    # ------------------------------------------------------------ helpers
    def _compact_objects(self) -> dict[int, int]:
        """Object id -> body id of every compact task object."""
        base = self.base
        model, data = base.model, base.data
        geom_object = base._geom_to_object_table()
        out = {}
        for oid, name in base.object_names.items():
            bid = model.body(name).id
            geoms = np.flatnonzero(geom_object == oid)
            if len(geoms) == 0:
                continue
            reach = np.linalg.norm(data.geom_xpos[geoms] - data.xipos[bid], axis=1) + model.geom_rbound[geoms]
            if float(reach.max()) <= COMPACT_RADIUS:
                out[oid] = bid
        return out

    def _audit(self, obs: dict) -> None:
        seg = obs.get(f"{self.wrapper.config.camera}_segmentation")
        names = self.base.object_names
        if seg is not None:
            counts = np.bincount(seg.ravel().astype(np.int64), minlength=len(names) + 1)
            self.in_frame |= {names[k] for k in np.flatnonzero(counts >= SEEN_FRACTION * seg.size) if k in names}
        for i, node in enumerate(self.wrapper.nodes):
            if not node.visible or node.mask is None:
                continue
            oid = None
            if seg is not None and seg.shape == node.mask.shape:
                ids = seg[node.mask]
                ids = ids[ids > 0]
                if ids.size:
                    oid = int(np.bincount(ids).argmax())
            if oid is None:
                continue
            first = self.first_object.setdefault(i, oid)
            if oid != first:
                self.swaps += 1
            name = names.get(oid, str(oid))
            self.visible_steps[name] = self.visible_steps.get(name, 0) + 1
            if oid in self._compact:
                err = float(np.linalg.norm(node.centroid - self.base.data.xipos[self._compact[oid]]))
                self.worst[name] = max(self.worst.get(name, 0.0), err)
                if err > CENTROID_TOLERANCE:
                    self.centroid_errors[name] = self.centroid_errors.get(name, 0) + 1
                if self.record_nodes:
                    self.node_records.append(NodeRecord(name, err, touches_border(node.mask), int(node.mask.sum()),
                                                        bool(self.base.holding(name))))

    def result(self, success: bool, steps: int | None = None) -> dict[str, Any]:
        """``failure``, ``perception_errors`` and ``perception_stage_ms`` (mean ms per step of each stage of the
        graph's update over `steps` steps, and the entity extraction's ms, once per task) for the episode row."""
        if self.wrapper is None:
            return {"failure": None if success else "policy", "perception_errors": None, "perception_stage_ms": None}
        graph = self.wrapper.graph
        n = max(int(steps or 1), 1)
        stage_ms = {k: round(1e3 * v / n, 4) for k, v in self.stage_s.items()}
        stage_ms["entity_extraction_once"] = round(1e3 * graph.extraction_s, 4)
        never = [e for e in graph.undetected_entities if set(graph.entity_objects.get(e, ())) & self.in_frame]
        errors = {"never_detected": never, "identity_swaps": self.swaps,
                  "centroid_error_steps": dict(sorted(self.centroid_errors.items())),
                  "visible_steps": dict(sorted(self.visible_steps.items())),
                  "max_centroid_error_m": {k: round(v, 4) for k, v in sorted(self.worst.items())}}
        off = [k for k, n in self.centroid_errors.items() if n > CENTROID_ERROR_SHARE * self.visible_steps[k]]
        errors["centroid_faults"] = sorted(off)
        faulty = had_fault(errors)
        return {"failure": None if success else ("perception" if faulty else "policy"), "perception_errors": errors,
                "perception_stage_ms": stage_ms}


class GraspProbe:
    """`run_episode` hooks (``on_reset``, ``on_step``) recording what the gripper held and how near it came to each
    task object; `result()` gives the row's ``grasped``, ``closest_m`` and ``episode_info``."""

    def __init__(self, env):
        self.base = env.unwrapped

    def on_reset(self, obs, info) -> None:
        base = self.base
        self.names = list(base.object_names.values())
        self.bodies = np.array([base.model.body(n).id for n in self.names])
        self.closest = np.full(len(self.names), np.inf)
        self.grasped: list[str] = []
        self.info = {k: _plain(v) for k, v in sorted(base._episode_info().items())}
        self._observe()

    def on_step(self, step) -> None:
        self._observe()

    def _observe(self) -> None:
        base = self.base
        dist = np.linalg.norm(base.data.xipos[self.bodies] - base.grip_position(), axis=1)
        self.closest = np.minimum(self.closest, dist)
        for name in self.names:
            if name not in self.grasped and base.holding(name):
                self.grasped.append(name)

    def result(self) -> dict[str, Any]:
        return {"grasped": list(self.grasped),
                "closest_m": {n: round(float(d), 4) for n, d in zip(self.names, self.closest, strict=True)},
                "episode_info": self.info}


def _plain(value):
    """A JSON-safe copy of an episode-info value (numpy scalars and arrays to Python numbers and lists)."""
    return value.tolist() if isinstance(value, np.ndarray | np.generic) else value


def had_fault(errors: dict[str, Any] | None) -> bool | None:
    """Whether an audited episode's `perception_errors` hold a perception fault (None: not audited). Counted on
    successful episodes too, where it gives the base rate a failure's "perception" blame is read against."""
    if not errors:
        return None
    return bool(errors["never_detected"] or errors["identity_swaps"] or errors["centroid_faults"])


__all__ = ["CENTROID_ERROR_SHARE", "CENTROID_TOLERANCE", "COMPACT_RADIUS", "SEEN_FRACTION", "GraspProbe",
           "PerceptionAudit", "find_graph_wrapper", "had_fault"]
