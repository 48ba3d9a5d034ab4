"""The benchmark grid: tasks with their scenarios, the methods, the tiers. Sweeps run it; the leaderboard page
lists the cells of it that have no results yet."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sg_bench.bench.results import scenario_of
from sg_bench.envs import ALL_IDS, SPOT_IDS, TABLETOP_IDS, scenarios, task_name
from sg_bench.errors import ConfigError
from sg_bench.tiers import get_tier

# Every task's scenarios, as `sg_bench.envs` declares them beside the registrations.
SCENARIOS: dict[str, tuple[dict[str, Any], ...]] = {env_id: scenarios(env_id) for env_id in ALL_IDS}
EXPERT_METHODS = ("expert_privileged", "expert_observed", "expert_memoryless")
# The learned methods (presets of `sg_bench.agents.presets.METHODS`): baselines, ours, then our ablations.
LEARNED_METHODS = ("rgb", "visible_objects", "ptp", "scene_graph", "sg_no_3d", "sg_no_location", "oracle_state")
ABLATIONS = {"sg_no_3d": "scene_graph", "sg_no_location": "scene_graph"}
METHODS = EXPERT_METHODS + LEARNED_METHODS


@dataclass(frozen=True, order=True)
class Cell:
    """One (task, scenario, method, tier, training seed) of the grid."""

    env_id: str
    method: str
    tier: str
    seed: int = 0
    """Training seed (demos, initialisation); expert cells use 0."""
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())

    @property
    def kwargs(self) -> dict[str, Any]:
        return dict(self.env_kwargs)

    @property
    def task(self) -> str:
        return task_name(self.env_id)

    @property
    def scenario(self) -> str:
        return scenario_of(self.env_id, self.kwargs)

    @property
    def is_expert(self) -> bool:
        return self.method in EXPERT_METHODS

    @property
    def name(self) -> str:
        """A path-safe id: ``quick/CleanTable/num_toys2/scene_graph/seed0``."""
        return f"{self.tier}/{self.task}/{self.scenario.replace('=', '')}/{self.method}/seed{self.seed}"


def resolve_tasks(spec: str) -> tuple[str, ...]:
    """``all``, ``tabletop``, ``spot`` or comma-separated names / ids (``PineappleBowl,sg_bench/ThrowTrash-v0``)."""
    groups = {"all": ALL_IDS, "tabletop": TABLETOP_IDS, "spot": SPOT_IDS}
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        if part in groups:
            out.extend(groups[part])
            continue
        match = [e for e in ALL_IDS if part in (e, task_name(e))]
        if not match:
            raise ConfigError(f"unknown task {part!r}: use all, tabletop, spot or names from "
                             f"{[task_name(e) for e in ALL_IDS]}")
        out.extend(match)
    return tuple(dict.fromkeys(out))


def resolve_methods(spec: str) -> tuple[str, ...]:
    """``all``, ``experts``, ``learned`` or comma-separated method names."""
    groups = {"all": METHODS, "experts": EXPERT_METHODS, "learned": LEARNED_METHODS}
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        if part in groups:
            out.extend(groups[part])
        elif part in METHODS:
            out.append(part)
        else:
            raise ConfigError(f"unknown method {part!r}: use all, experts, learned or one of {METHODS}")
    return tuple(dict.fromkeys(out))


def resolve_scenarios(spec: str, tasks: tuple[str, ...]) -> tuple[str, ...] | None:
    """``all`` (None: no filter) or comma-separated scenario labels of the chosen tasks: ``num_toys=2`` or
    ``num_toys2`` (the cell-name form), ``default``."""
    if spec.strip() == "all":
        return None
    known = {scenario_of(e, k): None for e in tasks for k in SCENARIOS[e]}
    by_name = {label.replace("=", ""): label for label in known}
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        label = part if part in known else by_name.get(part)
        if label is None:
            raise ConfigError(f"unknown scenario {part!r} for tasks {[task_name(e) for e in tasks]}: "
                              f"use all or some of {list(known)}")
        out.append(label)
    if not out:
        raise ConfigError("scenarios is empty: use all or comma-separated labels such as num_toys=2")
    return tuple(dict.fromkeys(out))


def grid(tasks: tuple[str, ...], methods: tuple[str, ...], tier: str, seeds: int,
         scenarios: tuple[str, ...] | None = None) -> list[Cell]:
    """Every cell; expert cells once (seed 0: they do not train), learned cells for seeds 0..seeds-1.
    ``scenarios`` (labels from `resolve_scenarios`) keeps only those scenarios; None keeps all."""
    get_tier(tier)
    if seeds < 1:
        raise ConfigError(f"seeds={seeds} must be >= 1")
    cells = []
    for env_id in tasks:
        for kwargs in SCENARIOS[env_id]:
            if scenarios is not None and scenario_of(env_id, kwargs) not in scenarios:
                continue
            for method in methods:
                for seed in ([0] if method in EXPERT_METHODS else range(seeds)):
                    cells.append(Cell(env_id, method, tier, seed, tuple(sorted(kwargs.items()))))
    return cells


__all__ = ["ABLATIONS", "Cell", "EXPERT_METHODS", "LEARNED_METHODS", "METHODS", "SCENARIOS", "grid",
           "resolve_methods", "resolve_scenarios", "resolve_tasks"]
