"""How long each scenario's cheapest learner (``oracle_state``) needs: its in-training success against steps, epochs
and CPU minutes, on a longer budget than the quick tier's.

    python benchmarks/learnability.py run --scenario ThrowTrash --steps 40000 [--demos 400] [--root runs/learnability]
    python benchmarks/learnability.py report [--root runs/learnability] [--out leaderboard/diagnostics/learnability]

``run`` collects the scenario's quick-tier demos (the same 200 successful demos from seed 0 as the sweep's store,
in ``obs_mode="state"``: the privileged state policy needs no camera, so collection skips rendering) and trains the
quick ``oracle_state`` recipe with ``train.steps`` raised to ``--steps`` (the cosine schedule stretches with it) and
an in-training evaluation on 20 validation seeds every ``--steps / 10`` steps. Both stages resume where they stopped.
``--demos N`` trains on N demos instead (seeds 0 on, so the first 200 are the default store's; its own store
``data_demosN`` and run ``..._demosN``): with the steps held, it separates the data from the budget.

``report`` reads every run's ``evals.csv`` and ``config.json``, and the quick tier's own ``oracle_state`` curves
(8k steps, from ``leaderboard/learning_curves/curves.csv``: the committed cells' runs), and writes ``curves.csv``
(one row per evaluation, with epochs = samples seen / training windows where the run recorded its windows),
``summary.csv`` (per scenario and run: best in-training success, where it was reached, the last point) and
``learnability.png`` (success against CPU minutes, one panel per scenario), and copies each run's logs
(`RUN_LOGS`) to ``OUT/runs/<scenario>/<run>/``. The runs it reads are those under ``--root`` and those whose logs an
earlier report copied there, so a machine without the earlier runs writes the whole report.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

SCENARIOS = {
    "PineappleBowl": ("sg_bench/PineappleBowl-v0", {}),
    "FeedGiraffe": ("sg_bench/FeedGiraffe-v0", {}),
    "FeedAnimals": ("sg_bench/FeedAnimals-v0", {}),
    "CleanTable1": ("sg_bench/CleanTable-v0", {"num_toys": 1}),
    "CleanTable2": ("sg_bench/CleanTable-v0", {"num_toys": 2}),
    "CleanTable3": ("sg_bench/CleanTable-v0", {"num_toys": 3}),
    "ThrowTrash": ("sg_bench/ThrowTrash-v0", {}),
    "HeatUpTea": ("sg_bench/HeatUpTea-v0", {}),
    "HeatUpTeaLong": ("sg_bench/HeatUpTeaLong-v0", {}),
    # the same Spot tasks with the grip point's world position in the proprioception (the representation probe)
    "ThrowTrashGrip": ("sg_bench/ThrowTrash-v0", {"grip_in_proprio": True}),
    "HeatUpTeaGrip": ("sg_bench/HeatUpTea-v0", {"grip_in_proprio": True}),
    # the same Spot tasks with the objects' poses in the robot's base frame (the frame probe)
    "ThrowTrashBody": ("sg_bench/ThrowTrash-v0", {"state_frame": "body"}),
    "HeatUpTeaBody": ("sg_bench/HeatUpTea-v0", {"state_frame": "body"}),
    # ...and demos whose grasp stops vary (the expert's stop="varied"; the data probe)
    "ThrowTrashStop": ("sg_bench/ThrowTrash-v0", {}),
    "HeatUpTeaStop": ("sg_bench/HeatUpTea-v0", {}),
    "ThrowTrashBodyStop": ("sg_bench/ThrowTrash-v0", {"state_frame": "body"}),  # both
    "HeatUpTeaBodyStop": ("sg_bench/HeatUpTea-v0", {"state_frame": "body"}),
    # ...with the stop before the microwave door's handle varied too (stop="varied_all")
    "HeatUpTeaBodyStopAll": ("sg_bench/HeatUpTea-v0", {"state_frame": "body"}),
    # ...with the door handle's position in the state (`grasp_points_in_state`; the grasp-target probe)
    "HeatUpTeaBodyStopHandle": ("sg_bench/HeatUpTea-v0", {"state_frame": "body", "grasp_points_in_state": True}),
    # ...with DART demos: the base's walks executed with noise, the expert's corrections the labels (the drift probe)
    "HeatUpTeaBodyStopDart": ("sg_bench/HeatUpTea-v0", {"state_frame": "body"}),
    # HeatUpTeaLong with HeatUpTea's best recipe: the base frame and varied stops
    "HeatUpTeaLongBodyStop": ("sg_bench/HeatUpTeaLong-v0", {"state_frame": "body"}),
    # ...and the state through a symlog before its normalisation (the resolution probe: 1 cm beside 28 m)
    "HeatUpTeaLongBodyStopSymlog": ("sg_bench/HeatUpTeaLong-v0", {"state_frame": "body"}),
    "HeatUpTeaBodyStopSymlog": ("sg_bench/HeatUpTea-v0", {"state_frame": "body"}),
}
EXPERT_OPTIONS = {"ThrowTrashStop": {"stop": "varied"}, "HeatUpTeaStop": {"stop": "varied"},
                  "ThrowTrashBodyStop": {"stop": "varied"}, "HeatUpTeaBodyStop": {"stop": "varied"},
                  "HeatUpTeaBodyStopAll": {"stop": "varied_all"}, "HeatUpTeaBodyStopHandle": {"stop": "varied"},
                  "HeatUpTeaBodyStopDart": {"stop": "varied"}, "HeatUpTeaLongBodyStop": {"stop": "varied"},
                  "HeatUpTeaLongBodyStopSymlog": {"stop": "varied"}, "HeatUpTeaBodyStopSymlog": {"stop": "varied"}}
"""The scripted expert's options (`sg-bench collect --expert-option`) of the scenarios that collect with any."""
ACTION_NOISE = {"HeatUpTeaBodyStopDart": 0.1}
"""The execution noise (`sg-bench collect --action-noise`) of the scenarios whose demos are DART-style: 0.1 is the
most at which HeatUpTea's expert still succeeded on every seed (`benchmarks/expert_noise.py`; 0.2: 1 of 6)."""
OBS_OPTIONS = {"HeatUpTeaLongBodyStopSymlog": {"state_symlog": 0.5}, "HeatUpTeaBodyStopSymlog": {"state_symlog": 0.5}}
"""The agent's `ObsConfig` fields that a scenario changes from the quick recipe's (0.5 m: the arm's reach)."""
DEMOS = 200
RUN_LOGS = ("evals.csv", "loss.csv", "config.json", "command.json", "sessions.csv")


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_paths(root: Path, scenario: str, steps: int, seed: int, demos: int = DEMOS) -> tuple[Path, Path]:
    """The demo store and the run folder of a run: the default count's store is ``data``, another count's
    ``data_demosN`` (and its run's name ends in ``_demosN``), so runs on different demo counts never share either."""
    suffix = "" if demos == DEMOS else f"_demos{demos}"
    return root / scenario / f"data{suffix}", root / scenario / f"oracle_state_steps{steps}_seed{seed}{suffix}"


def run(args) -> int:
    from sg_bench.agents import make_config, train
    from sg_bench.data.collect import collect

    env_id, kwargs = SCENARIOS[args.scenario]
    if args.demos < 1:
        print(f"--demos {args.demos}: give at least 1 demo (the quick tier's count is {DEMOS})", file=sys.stderr)
        return 2
    if not 1 <= args.evals <= args.steps:
        print(f"--evals {args.evals}: give 1 to --steps ({args.steps}) in-training evaluations (default 10)",
              file=sys.stderr)
        return 2
    store, out = run_paths(Path(args.root), args.scenario, args.steps, args.seed, args.demos)
    collect(env_id, args.demos, store, seed=0, workers=args.workers, env_kwargs=kwargs, obs_mode="state",
            progress=not args.quiet, expert_options=EXPERT_OPTIONS.get(args.scenario),
            action_noise=ACTION_NOISE.get(args.scenario, 0.0))
    every = max(args.steps // args.evals, 1)
    cfg = make_config("oracle_state", "quick", steps=args.steps, eval_every=every, checkpoint_every=every,
                      seed=args.seed)
    if args.scenario in OBS_OPTIONS:
        cfg = replace(cfg, obs=replace(cfg.obs, **OBS_OPTIONS[args.scenario]))
    out.mkdir(parents=True, exist_ok=True)
    (out / "command.json").write_text(json.dumps({"argv": sys.argv, "commit": _commit(),
                                                   "machine": platform.node(), "processor": platform.processor()}))
    summary = train(cfg, store, out, threads=args.threads, eval_workers=args.eval_workers, progress=not args.quiet)
    print(json.dumps(summary, default=str))
    return 0


def _scenario_label(kwargs: dict) -> str:
    return "default" if not kwargs else ",".join(f"{k}{v}" for k, v in sorted(kwargs.items()))


def _windows(config: dict) -> int | None:
    return (config.get("dataset") or {}).get("train_windows")


def copy_run_logs(root: Path, dest_root: Path) -> None:
    """Each run's own logs (`RUN_LOGS`, small) to ``dest_root/<scenario>/<run>/``, beside the tables."""
    for run in sorted(root.glob("*/oracle_state_*/")):
        dest = dest_root / run.parent.name / run.name
        dest.mkdir(parents=True, exist_ok=True)
        for name in RUN_LOGS:
            if (run / name).exists():
                shutil.copyfile(run / name, dest / name)


def run_dirs(root: Path, copies: Path) -> list[Path]:
    """Every run's folder with an ``evals.csv``: those under `root` (the working runs), then the logs that an earlier
    ``report`` copied to `copies` (``<scenario>/<run>/``) of runs no longer under `root`: the report is whole on a
    machine that has only some of the runs, or none."""
    live = sorted(e.parent for e in root.glob("*/oracle_state_*/evals.csv"))
    have = {(d.parent.name, d.name) for d in live}
    kept = [e.parent for e in sorted(copies.glob("*/oracle_state_*/evals.csv"))
            if (e.parent.parent.name, e.parent.name) not in have]
    return live + kept


def report(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root, out = Path(args.root), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for run_dir in run_dirs(root, out / "runs"):
        evals = run_dir / "evals.csv"
        scenario, run_name = run_dir.parent.name, run_dir.name
        config = json.loads((run_dir / "config.json").read_text())
        batch = config["config"]["train"]["batch_size"]
        windows = _windows(config)
        for r in csv.DictReader(open(evals)):
            step = int(r["step"])
            rows.append({"scenario": scenario, "run": run_name, "step": step,
                         "epochs": f"{step * batch / windows:.1f}" if windows else "",
                         "cpu_minutes": r["cpu_minutes"], "episodes": r["episodes"],
                         "success_rate": r["success_rate"], "mean_subtasks": r["mean_subtasks"]})
    quick = Path(args.quick_curves)
    if quick.exists():
        # the tier's own demos are the default expert's: a scenario of other expert options has no quick cell
        names = {(env_id.split("/")[1].rsplit("-v", 1)[0], _scenario_label(kwargs)): s
                 for s, (env_id, kwargs) in SCENARIOS.items() if s not in EXPERT_OPTIONS}
        for r in csv.DictReader(open(quick)):
            if r["method"] != "oracle_state" or r["tier"] != "quick" or r["current"] != "True":
                continue
            scenario = names.get((r["task"], r["scenario"]))
            if scenario:
                rows.append({"scenario": scenario, "run": "quick_tier_8000", "step": int(r["step"]), "epochs": "",
                             "cpu_minutes": r["cpu_minutes"], "episodes": r["episodes"],
                             "success_rate": r["success_rate"], "mean_subtasks": r["mean_subtasks"]})
    if not rows:
        print(f"no evals.csv under {root}/*/oracle_state_*/ or {out / 'runs'}/*/oracle_state_*/: run "
              "`learnability.py run` first", file=sys.stderr)
        return 1
    fields = list(rows[0])
    with open(out / "curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    scenarios = [s for s in SCENARIOS if any(r["scenario"] == s for r in rows)]
    summary = []
    for s in scenarios:
        for run_name in sorted({r["run"] for r in rows if r["scenario"] == s}):
            mine = [r for r in rows if r["scenario"] == s and r["run"] == run_name]
            best = max(mine, key=lambda r: (float(r["success_rate"]), -int(r["step"])))
            last = max(mine, key=lambda r: int(r["step"]))
            summary.append({"scenario": s, "run": run_name, "best_success": best["success_rate"],
                            "best_step": best["step"], "best_epochs": best["epochs"],
                            "best_cpu_minutes": best["cpu_minutes"], "last_step": last["step"],
                            "last_success": last["success_rate"], "last_mean_subtasks": last["mean_subtasks"],
                            "last_cpu_minutes": last["cpu_minutes"]})
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, list(summary[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(summary)
    cols = min(3, len(scenarios))
    nrows = (len(scenarios) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False, sharey=True)
    for ax, s in zip(axes.flat, scenarios, strict=False):  # the grid may have more axes than scenarios
        for run_name in sorted({r["run"] for r in rows if r["scenario"] == s}):
            mine = sorted((r for r in rows if r["scenario"] == s and r["run"] == run_name), key=lambda r: r["step"])
            ax.plot([float(r["cpu_minutes"]) for r in mine], [float(r["success_rate"]) for r in mine], "o-",
                    label=run_name.replace("oracle_state_", ""))
        ax.axhline(0.8, color="grey", lw=0.8, ls="--")
        ax.set_title(s)
        ax.set_xlabel("training CPU minutes")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(scenarios):]:
        ax.axis("off")
    axes[0][0].set_ylabel("in-training success (20 seeds)")
    fig.tight_layout()
    fig.savefig(out / "learnability.png", dpi=110)
    copy_run_logs(root, out / "runs")
    print(f"wrote {out / 'curves.csv'}, {out / 'summary.csv'}, {out / 'learnability.png'} and the runs' logs "
          f"under {out / 'runs'}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--scenario", required=True, choices=sorted(SCENARIOS))
    r.add_argument("--steps", type=int, default=40_000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--demos", type=int, default=DEMOS, help=f"successful demos to train on (default {DEMOS})")
    r.add_argument("--evals", type=int, default=10,
                   help="in-training evaluations (and snapshots), evenly spaced; the weights do not depend on it")
    r.add_argument("--root", default="runs/learnability")
    r.add_argument("--threads", type=int, default=1)
    r.add_argument("--workers", type=int, default=1, help="collection processes")
    r.add_argument("--eval-workers", type=int, default=1)
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=run)
    q = sub.add_parser("report")
    q.add_argument("--root", default="runs/learnability")
    q.add_argument("--out", default="leaderboard/diagnostics/learnability")
    q.add_argument("--quick-curves", default="leaderboard/learning_curves/curves.csv",
                   help="the committed learning curves, whose quick-tier oracle_state runs are drawn beside")
    q.set_defaults(func=report)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
