"""What `SceneGraphConfig.edge_hold` does to the graph's centroids: the same expert episodes under
``edge_hold=0`` (the committed recipe: every view updates a node's centroid) and under each value given, audited
against the simulator with `PerceptionAudit`.

    python benchmarks/edge_hold.py [--tasks CleanTable:num_toys=3,ThrowTrash,...] [--episodes 3] \
        [--values 0.02,0.05]

The experts act on the simulator's state, so every setting sees the same trajectory (checked: the same steps and
outcome per seed) and the difference is the wrapper's alone. For each task and setting it prints, over the
visible steps of every compact object's node (the audit's ``record_nodes``), the steps with a centroid more than
5 cm from the object's centre of mass (all of them, those whose mask touches the image border, those while the
gripper held the object), the mean and worst error, and how many episodes the audit gives a centroid fault; the
ratio column is the error steps against ``edge_hold=0`` in the same run.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import sg_bench  # noqa: F401  (registers the envs)
from sg_bench.bench.attribution import CENTROID_TOLERANCE, PerceptionAudit
from sg_bench.envs.experts import make_expert
from sg_bench.envs.rollout import run_episode
from sg_bench.wrappers import SceneGraphObservation

DEFAULT_TASKS = "CleanTable:num_toys=3,PineappleBowl,FeedAnimals,FeedGiraffe,ThrowTrash"


def parse_task(spec: str) -> tuple[str, dict]:
    """``"CleanTable:num_toys=3"`` -> ("sg_bench/CleanTable-v0", {"num_toys": 3})."""
    name, _, args = spec.partition(":")
    kwargs = {}
    for item in filter(None, args.split(";")):
        key, _, value = item.partition("=")
        kwargs[key] = int(value) if value.lstrip("-").isdigit() else value
    return f"sg_bench/{name}-v0", kwargs


def audit(env_id: str, kwargs: dict, edge_hold: float, seeds: range) -> tuple[list, list[int], int]:
    """The node records of `seeds`' expert episodes, their (steps, success) and the episodes with a fault."""
    env = SceneGraphObservation(gym.make(env_id, **kwargs), edge_hold=edge_hold)
    records, outcomes, faults = [], [], 0
    try:
        for seed in seeds:
            a = PerceptionAudit(env, record_nodes=True)
            rec = run_episode(env, make_expert(env), seed, on_reset=[a.on_reset], on_step=[a.on_step])
            records += a.node_records
            outcomes.append((rec.steps, rec.success))
            faults += bool(a.result(rec.success, rec.steps)["perception_errors"]["centroid_faults"])
    finally:
        env.close()
    return records, outcomes, faults


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=DEFAULT_TASKS, help="comma-separated Task[:key=value;...]")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--values", default="0.02,0.05", help="edge_hold values to compare against 0")
    args = ap.parse_args()
    values = [0.0] + [float(v) for v in args.values.split(",")]
    seeds = range(args.episodes)
    print(f"expert episodes, seeds {seeds.start}-{seeds.stop - 1}; error: centroid more than "
          f"{CENTROID_TOLERANCE * 100:.0f} cm from the centre of mass, over every visible step of a compact object")
    print(f"{'task':26s} {'edge_hold':>9s} {'visible':>7s} {'error':>6s} {'border':>6s} {'held':>5s} "
          f"{'mean cm':>7s} {'max cm':>6s} {'faulty eps':>10s} {'error vs 0':>10s}")
    for spec in args.tasks.split(","):
        env_id, kwargs = parse_task(spec)
        base_errors, base_outcomes = None, None
        for value in values:
            records, outcomes, faults = audit(env_id, kwargs, value, seeds)
            if base_outcomes is None:
                base_outcomes = outcomes
            elif outcomes != base_outcomes:
                raise SystemExit(f"{spec}: the expert's episodes differ between settings ({outcomes} against "
                                 f"{base_outcomes}): the comparison would not be the wrapper's alone")
            err = np.array([r.error_m for r in records])
            bad = [r for r in records if r.error_m > CENTROID_TOLERANCE]
            base_errors = len(bad) if base_errors is None else base_errors
            ratio = f"{len(bad) / base_errors:.2f}" if base_errors else "-"
            print(f"{spec:26s} {value:9.3f} {len(records):7d} {len(bad):6d} {sum(r.at_border for r in bad):6d} "
                  f"{sum(r.held for r in bad):5d} {100 * err.mean():7.2f} {100 * err.max():6.1f} "
                  f"{faults:>4d} of {len(seeds):<3d} {ratio:>10s}")
        print(f"{'':26s} expert: {sum(s for _, s in base_outcomes)} of {len(seeds)} succeeded, "
              f"{sum(n for n, _ in base_outcomes)} steps")


if __name__ == "__main__":
    main()
