"""Learning curves of the sweep's training runs: in-training success against CPU minutes, per task and method.

    python benchmarks/learning_curves.py [--root runs/sweep] [--tier quick] [--out leaderboard/learning_curves]

Reads every ``<root>/<tier>/<task>/<scenario>/<method>/seed<k>/train-<hash>/evals.csv`` (written by
`sg_bench.agents.train` every ``eval_every`` steps: the EMA weights on ``eval_episodes`` seeds EVAL_SEED + k) and
``config.json`` beside it (the run's resolved config), and writes ``curves.csv`` (one row per evaluation) and one
PNG per task and scenario. Only runs whose config is the cell's current preset are drawn unless ``--all``; the
in-training evaluations use fewer episodes than the leaderboard's 50, so the final point and the leaderboard's
figure differ by sampling.

Run folders are working files (``runs/`` is not committed) while ``curves.csv`` is: rows of a run that is no
longer on disk are kept from the existing ``curves.csv`` (a run on disk replaces its old rows of the steps it has
evaluated, so a run trained again, part of the way so far, keeps its committed later points), so the curves grow
over sessions like the results log. Each row carries its run's recipe hash (the resolved config without
PTP's frozen-encoder path), and ``current`` is recomputed against today's presets for every row.
"""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sg_bench.agents.config import config_from_dict, config_to_dict  # noqa: E402
from sg_bench.agents.presets import make_config  # noqa: E402
from sg_bench.bench.leaderboard import METHOD_COLORS, RC  # noqa: E402
from sg_bench.bench.results import config_hash  # noqa: E402

FIELDS = ("tier", "task", "scenario", "method", "seed", "run", "recipe", "current", "step", "cpu_minutes",
          "episodes", "success_rate", "mean_subtasks")
RUN_KEY = ("tier", "task", "scenario", "method", "seed", "run")


def _unfrozen(cfg):
    """The config without PTP's frozen-encoder path (where the source checkpoint lives is not the recipe)."""
    return replace(cfg, encoder=replace(cfg.encoder, frozen_from=""))


def recipe(cfg) -> str:
    return config_hash(config_to_dict(_unfrozen(cfg)))[:10]


def runs(root: Path, tier: str):
    for evals in sorted((root / tier).glob("*/*/*/seed*/train-*/evals.csv")):
        run = evals.parent
        seed_dir, method_dir, scen_dir, task_dir = run.parent, run.parent.parent, run.parents[2], run.parents[3]
        resolved = config_from_dict(json.loads((run / "config.json").read_text())["config"])
        with evals.open() as f:
            for row in csv.DictReader(f):
                yield {"tier": tier, "task": task_dir.name, "scenario": scen_dir.name, "method": method_dir.name,
                       "seed": int(seed_dir.name[4:]), "run": run.name, "recipe": recipe(resolved),
                       "step": int(row["step"]), "cpu_minutes": float(row["cpu_minutes"]),
                       "episodes": int(row["episodes"]), "success_rate": float(row["success_rate"]),
                       "mean_subtasks": float(row["mean_subtasks"])}


def merged(found: list[dict], committed: Path, tier: str) -> tuple[list[dict], list[dict]]:
    """(rows of `tier`: the runs on disk plus the committed rows of runs no longer on disk, `current` recomputed;
    the committed rows of other tiers, unchanged)."""
    on_disk = {(*(str(r[k]) for k in RUN_KEY), str(r["step"])) for r in found}
    kept, other = [], []
    if committed.exists():
        with committed.open() as f:
            for row in csv.DictReader(f):
                if row["tier"] != tier:
                    other.append(row)
                    continue
                if (*(row[k] for k in RUN_KEY), row["step"]) in on_disk or not row.get("recipe"):
                    continue
                kept.append({**row, "seed": int(row["seed"]), "step": int(row["step"]),
                             "cpu_minutes": float(row["cpu_minutes"]), "episodes": int(row["episodes"]),
                             "success_rate": float(row["success_rate"]), "mean_subtasks": float(row["mean_subtasks"])})
    rows = sorted(found + kept, key=lambda r: (*(str(r[k]) for k in RUN_KEY), r["step"]))
    presets: dict[tuple, str] = {}
    for r in rows:
        key = (r["method"], r["seed"])
        if key not in presets:
            presets[key] = recipe(make_config(r["method"], tier, seed=r["seed"]))
        r["current"] = r["recipe"] == presets[key]
    return rows, other


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default="runs/sweep")
    parser.add_argument("--tier", default="quick")
    parser.add_argument("--out", default="leaderboard/learning_curves")
    parser.add_argument("--all", action="store_true", help="also draw runs of superseded recipes (dashed)")
    args = parser.parse_args()
    out = Path(args.out)
    rows, other_tiers = merged(list(runs(Path(args.root), args.tier)), out / "curves.csv", args.tier)
    if not rows:
        raise SystemExit(f"no evals.csv under {args.root}/{args.tier}: train with eval_every > 0 (the quick tier does)")
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "curves.csv.tmp"
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, FIELDS, lineterminator="\n")
        w.writeheader()
        w.writerows(other_tiers + rows)
    tmp.replace(out / "curves.csv")
    print("| task | scenario | method | run | current recipe | success at step (CPU min) |")
    print("|---|---|---|---|---|---|")
    groups: dict[tuple, dict[tuple, list[dict]]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["scenario"]), {}).setdefault((r["method"], r["seed"], r["run"]), []).append(r)
    with plt.rc_context(RC):
        for (task, scen), by_run in sorted(groups.items()):
            fig, ax = plt.subplots(figsize=(5.0, 3.2))
            for (method, _seed, run), pts in sorted(by_run.items()):
                cur = pts[0]["current"]
                print(f"| {task} | {scen} | {method} | {run} | {'yes' if cur else 'no'} | "
                      + ", ".join(f"{100 * p['success_rate']:.0f} % @ {p['step']} ({p['cpu_minutes']:.0f})"
                                  for p in pts)
                      + " |")
                if not cur and not args.all:
                    continue
                ax.plot([p["cpu_minutes"] for p in pts], [100 * p["success_rate"] for p in pts], marker="o", ms=3,
                        color=METHOD_COLORS.get(method, "k"), ls="-" if cur else "--",
                        label=f"{method}" + ("" if cur else " (old recipe)"))
            ax.set_xlabel("training CPU minutes (one core)")
            ax.set_ylabel(f"success, % of {pts[0]['episodes']} episodes")
            ax.set_ylim(-3, 103)
            ax.set_title(f"{task}{'' if scen == 'default' else f' ({scen})'}: in-training success ({args.tier})")
            ax.legend(fontsize=7, loc="lower right")
            fig.tight_layout()
            path = out / f"{args.tier}_{task}_{scen}.png".replace("=", "")
            fig.savefig(path, dpi=120)
            plt.close(fig)
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
