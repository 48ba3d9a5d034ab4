"""Where a graph policy's centroid faults come from: replay logged evaluation episodes and split each compact
object's centroid-error steps by whether its node's mask touched the image border (a partial view) and by mask size.

    python benchmarks/centroid_audit.py --task CleanTable --scenario num_toys=3 --method scene_graph \
        [--results leaderboard/results.jsonl] [--failure perception] [--episodes 3]

Picks the logged rows of one cell (newest config hash; ``--failure`` keeps only rows blamed on it), rebuilds each
row's policy from its checkpoint (`sg_bench.bench.learned.checkpoint_eval`) and env stack, replays the row's seed
with the same `PerceptionAudit` the evaluation ran, and checks first that the replay reproduces the row
(``max_centroid_error_m`` and ``centroid_error_steps``; a replay that does not is reported, not used). The audit's
per-node records (``record_nodes=True``: every visible node of a compact object on every step) give the centroid
error against the object's centre of mass, whether the node's mask touches the image border, the mask's pixels,
and whether the gripper held the object.

It answers what the leaderboard's ``failed: perception`` column cannot: whether an episode's centroid fault is a
partial view at the frame's edge (the visible surface of an object cut by the border has its centroid off the
body's centre) or an error on a fully visible object. The checkpoints are working files under ``runs/``: the
cell must have been trained on this machine.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from sg_bench.bench.attribution import CENTROID_TOLERANCE, NodeRecord, PerceptionAudit
from sg_bench.bench.learned import checkpoint_eval
from sg_bench.bench.results import ResultsLog
from sg_bench.envs.rollout import run_episode


def cell_rows(results: str, task: str, scenario: str, method: str, failure: str | None) -> list[dict]:
    """The rows of the cell's newest config hash (the leaderboard's rule), optionally only those with `failure`."""
    rows = [r for r in ResultsLog(results).rows()
            if (r.get("task"), r.get("scenario"), r.get("method")) == (task, scenario, method)]
    if not rows:
        raise SystemExit(f"no rows for {task} {scenario} {method} in {results}")
    newest = rows[-1]["config_hash"]
    rows = [r for r in rows if r["config_hash"] == newest]
    if failure is not None:
        rows = [r for r in rows if r.get("failure") == failure]
    return rows


def replay(row: dict) -> tuple[dict, list[NodeRecord]]:
    """Replay `row`'s episode; returns its audited ``perception_errors`` and the audit's per-node records."""
    policy_cfg = row["config"]["policy"]
    agent, cfg = checkpoint_eval(policy_cfg["checkpoint"], row["env_id"], row["env_kwargs"])
    env = cfg.make_env()
    try:
        audit = PerceptionAudit(env, record_nodes=True)
        seed = int(row["seed"])
        on_reset = [lambda obs, info: agent.reset(seed=seed), audit.on_reset]
        rec = run_episode(env, agent, seed, on_reset=on_reset, on_step=[audit.on_step])
        return audit.result(rec.success, rec.steps)["perception_errors"], audit.node_records
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--method", default="scene_graph")
    ap.add_argument("--results", default="leaderboard/results.jsonl")
    ap.add_argument("--failure", default="perception", help="only rows with this failure ('' for every row)")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args()
    rows = cell_rows(args.results, args.task, args.scenario, args.method, args.failure or None)[: args.episodes]
    print(f"{args.task} {args.scenario} {args.method}: replaying {len(rows)} logged episodes "
          f"(error: centroid more than {CENTROID_TOLERANCE * 100:.0f} cm from the centre of mass)")
    totals: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0, 0])  # visible, error, error at border, error held
    for row in rows:
        checkpoint = row["config"]["policy"].get("checkpoint")
        if not checkpoint or not Path(checkpoint).is_file():
            print(f"seed {row['seed']}: checkpoint {checkpoint} is not on this machine (runs/ is a working folder): "
                  f"sweep the cell here first")
            continue
        errors, records = replay(row)
        logged = row["perception_errors"]
        same = (errors["max_centroid_error_m"] == logged["max_centroid_error_m"]
                and errors["centroid_error_steps"] == logged["centroid_error_steps"])
        print(f"seed {row['seed']}: replay {'reproduces' if same else 'DIFFERS FROM'} the logged row "
              f"(faults {logged['centroid_faults']}, error steps {logged['centroid_error_steps']})")
        if not same:
            continue
        for name in sorted({r.object for r in records}):
            mine = [r for r in records if r.object == name]
            bad = [r for r in mine if r.error_m > CENTROID_TOLERANCE]
            border, held = sum(r.at_border for r in bad), sum(r.held for r in bad)
            t = totals[name]
            t[0] += len(mine)
            t[1] += len(bad)
            t[2] += border
            t[3] += held
            px = f"{np.median([r.pixels for r in bad]):.0f}" if bad else "-"
            print(f"  {name:10s} visible {len(mine):4d}  error {len(bad):3d}  of them at the border "
                  f"{border:3d}, held {held:3d}; median mask px error / all "
                  f"{px} / {np.median([r.pixels for r in mine]):.0f}")
    print("total over the reproduced episodes:")
    for name, (vis, bad, border, held) in sorted(totals.items()):
        share = f"{border / bad:.0%}" if bad else "-"
        print(f"  {name:10s} visible {vis:5d}  error {bad:4d}  at the image border {border:4d} ({share})  held {held}")


if __name__ == "__main__":
    main()
