"""What imperfect perception costs a graph policy: success against the perception-noise level.

    python benchmarks/robustness.py run --checkpoint RUN/snapshots/step_N.pt [--levels oracle,mild,realistic,harsh]
        [--detector learned:PATH] [--episodes 50] [--results leaderboard/robustness/results.jsonl]
    python benchmarks/robustness.py report [--results leaderboard/robustness/results.jsonl]
        [--out leaderboard/robustness]

``run`` evaluates one checkpoint of a graph method (``scene_graph``, ``visible_objects``, ...) at every level of
`sg_bench.wrappers.perception.noise.NOISE_LEVELS` (or at the ``--levels`` given: ``mild:miss`` keeps one kind of a
level's errors, an ablation of what each kind costs), through ``sg-bench evaluate --checkpoint ... --perception-noise
LEVEL`` on the leaderboard's seeds; with ``--detector learned:PATH`` it also evaluates the checkpoint once with that
detector building its graph from RGB alone (``sg-bench evaluate --detector``, no added noise). The rows are
resumable, like every evaluation's. ``report`` writes ``robustness.csv`` (per task, method, the noise its demos'
graphs had in training, the evaluation's detector and level: success with its 95 % Wilson interval, the share of
episodes that reached the first subtask and the success of those) and
``robustness.png`` (success against the level, one panel per task; the learned detector is the last point, a
diamond where a level's noise was added on top of it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

LEVELS = ("oracle", "mild", "realistic", "harsh")
RESULTS = "leaderboard/robustness/results.jsonl"


def run(args) -> int:
    from sg_bench.cli import main

    runs = [["--perception-noise", level] for level in args.levels.split(",") if level]
    if args.detector is not None:
        runs.append(["--detector", args.detector])
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    for how in runs:
        code = main(["evaluate", "--checkpoint", args.checkpoint, "--episodes", str(args.episodes), *how,
                     "--results", args.results, "--workers", str(args.workers), *(["--quiet"] if args.quiet else [])])
        if code:
            return code
    return 0


LEARNED = "learned detector"
"""The report's name for an evaluation whose graph a learned detector built (from RGB alone, no added noise)."""


def _evaluated_under(row: dict) -> str:
    detector = row.get("perception_detector") or "ground_truth"
    if detector == "ground_truth":
        return row["perception_noise"]
    return LEARNED if row["perception_noise"] == "oracle" else f"{LEARNED} + {row['perception_noise']}"


def _trained_noise(row: dict) -> str:
    cfg = ((row.get("config") or {}).get("policy") or {}).get("agent_config") or {}
    graph = dict(map(tuple, (cfg.get("obs") or {}).get("graph_kwargs") or []))
    return graph.get("noise", "oracle")


def _appearance(row: dict) -> str:
    cfg = ((row.get("config") or {}).get("policy") or {}).get("agent_config") or {}
    return (cfg.get("encoder") or {}).get("appearance", "learned")


def report(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from sg_bench.bench.results import ResultsLog, wilson

    rows = [r for r in ResultsLog(args.results).rows() if r.get("perception_noise") is not None]
    if not rows:
        print(f"{args.results} holds no row of a graph policy under perception noise: run `run` first", file=sys.stderr)
        return 1
    df = pd.DataFrame([{"task": r["task"], "scenario": r["scenario"], "method": r["method"],
                        "train_seed": r.get("train_seed"), "trained_noise": _trained_noise(r),
                        "appearance": _appearance(r),
                        "noise": _evaluated_under(r), "success": bool(r["success"]),
                        "first": (r.get("subtasks_completed") or 0) >= 1,
                        "first_name": (r.get("subtask_names") or ["the first subtask"])[0],
                        "checkpoint_step": ((r.get("config") or {}).get("policy") or {}).get("checkpoint_step"),
                        "git_commit": r.get("git_commit"), "machine": r.get("machine")} for r in rows])
    keys = ["task", "scenario", "method", "appearance", "trained_noise", "noise"]
    out = []
    for key, g in df.groupby(keys, sort=False):
        k, n = int(g["success"].sum()), len(g)
        lo, hi = wilson(k, n)
        first = int(g["first"].sum())
        out.append({**dict(zip(keys, key, strict=True)), "episodes": n, "successes": k, "success_rate": k / n,
                    "ci_low": lo, "ci_high": hi, "first_subtask": g["first_name"].iloc[0],
                    "reached_first": first / n, "success_given_first": k / first if first else None,
                    "train_seeds": sorted(set(g["train_seed"].dropna().astype(int))),
                    "checkpoint_steps": sorted(set(g["checkpoint_step"].dropna().astype(int))),
                    "git_commits": sorted(set(g["git_commit"].dropna()))})
    table = pd.DataFrame(out)
    ticks = (*LEVELS, LEARNED)
    table["level"] = [ticks.index(v) if v in ticks else len(ticks) for v in table["noise"]]
    table = table.sort_values(["task", "scenario", "method", "appearance", "trained_noise", "level"]).drop(
        columns="level")
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    table.to_csv(outdir / "robustness.csv", index=False)
    panels = list(table.groupby(["task", "scenario"], sort=True))
    curves = sorted(set(zip(table["method"], table["appearance"], table["trained_noise"], strict=True)))
    colours = {c: f"C{i % 10}" for i, c in enumerate(curves)}  # one colour per curve on every panel
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.4), squeeze=False)
    for ax, ((task, scenario), g) in zip(axes[0], panels, strict=True):
        for (method, appearance, trained), h in g.groupby(["method", "appearance", "trained_noise"], sort=True):
            colour, labelled = colours[(method, appearance, trained)], False
            noisy_learned = h["noise"].str.startswith(f"{LEARNED} + ")
            for part, marker, line in ((h[h["noise"].isin(LEVELS)], "o", "-"), (h[h["noise"] == LEARNED], "s", ""),
                                       (h[noisy_learned], "D", "")):
                if part.empty:  # the levels are a ladder (a line); the learned detector is a point of its own
                    continue  # (a diamond: the learned detector with a level's noise on top)
                x = [ticks.index(v) if v in ticks else ticks.index(LEARNED) for v in part["noise"]]
                y = 100 * part["success_rate"].to_numpy()
                err = [y - 100 * part["ci_low"].to_numpy(), 100 * part["ci_high"].to_numpy() - y]
                ax.errorbar(x, y, yerr=err, marker=marker, linestyle=line, capsize=3, color=colour,
                            label=None if labelled else f"{method}, {appearance} appearance, trained {trained}")
                labelled = True
        ax.set_xticks(range(len(ticks)), [t.replace(" ", "\n") for t in ticks])
        ax.set_ylim(0, 100)
        ax.set_title(task if scenario == "default" else f"{task} ({scenario})")
        ax.set_xlabel("perception at evaluation")
        ax.set_ylabel("success (%), 95 % Wilson interval")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "robustness.png", dpi=120)
    written = ["robustness.csv", "robustness.png", "README.md"]
    if _kinds_figure(table, outdir / "robustness_kinds.png"):
        written.insert(2, "robustness_kinds.png")
    lines = ["# What imperfect perception costs a graph policy", "",
             f"Written by `python benchmarks/robustness.py report --results {args.results} --out {args.out}` from "
             "the rows of `python benchmarks/robustness.py run --checkpoint ...` (`sg-bench evaluate --perception-noise"
             " LEVEL` on the leaderboard's seeds; `learned detector`: `sg-bench evaluate --detector learned:PATH`, "
             "the graph built from RGB alone by the segmenter of "
             "[diagnostics/learned_detector](../diagnostics/learned_detector/README.md)). Do not edit by hand. The "
             "levels are defined in "
             "[docs/scene_graph.md](../../docs/scene_graph.md#perception-noise-noiseoracle-mild-realistic-or-harsh).",
             "", "![success against the perception-noise level](robustness.png)", "",
             *(["![success with one kind of a level's errors at a time](robustness_kinds.png)", "",
                "`LEVEL:KIND` rows keep one kind of the level's errors and turn the others off "
                "(`sg-bench evaluate --perception-noise mild:miss`): what each kind costs alone, beside the "
                "checkpoint with no noise and with the whole level (dashed lines).", ""]
               if "robustness_kinds.png" in written else []),
             "Where the errors bite: `reached first subtask` is the share of episodes that completed the task's "
             "first subtask, `success once reached` the share of those that went on to succeed.", "",
             "| task | method | node appearance | trained under | evaluated under | episodes | success (95 % Wilson) "
             "| reached first subtask | success once reached | checkpoint step |",
             "|---|---|---|---|---|---:|---:|---:|---:|---:|"]
    for _, r in table.iterrows():
        once = "-" if pd.isna(r["success_given_first"]) else f"{100 * r['success_given_first']:.0f} %"
        lines.append(f"| {r['task']} ({r['scenario']}) | `{r['method']}` | {r['appearance']} | {r['trained_noise']} | "
                     f"{r['noise']} | "
                     f"{r['episodes']} | {100 * r['success_rate']:.0f} % [{100 * r['ci_low']:.0f}, "
                     f"{100 * r['ci_high']:.0f}] | {r['first_subtask']}: {100 * r['reached_first']:.0f} % | {once} | "
                     f"{', '.join(map(str, r['checkpoint_steps']))} |")
    (outdir / "README.md").write_text("\n".join(lines) + "\n")
    print(table.to_string(index=False))
    print(json.dumps({"wrote": [str(outdir / n) for n in written]}))
    return 0


def _kinds_figure(table, path: Path) -> bool:
    """Success with one kind of a level's errors at a time (``LEVEL:KIND`` rows), a bar per kind with its Wilson
    interval, beside the same checkpoint's oracle and whole-level success; False when no such row exists."""
    import matplotlib.pyplot as plt

    kinds = table[table["noise"].str.contains(":", regex=False)]
    if kinds.empty:
        return False
    groups = list(kinds.groupby(["task", "scenario", "method", "appearance", "trained_noise"], sort=True))
    fig, axes = plt.subplots(1, len(groups), figsize=(5.0 * len(groups), 3.4), squeeze=False)
    for ax, ((task, scenario, method, appearance, trained), g) in zip(axes[0], groups, strict=True):
        same = table[(table["task"] == task) & (table["scenario"] == scenario) & (table["method"] == method)
                     & (table["appearance"] == appearance) & (table["trained_noise"] == trained)]
        y = 100 * g["success_rate"].to_numpy()
        err = [y - 100 * g["ci_low"].to_numpy(), 100 * g["ci_high"].to_numpy() - y]
        ax.bar(range(len(g)), y, yerr=err, capsize=3, color="tab:blue", alpha=0.8)
        ax.set_xticks(range(len(g)), [v.partition(":")[2] for v in g["noise"]])
        levels = sorted({v.partition(":")[0] for v in g["noise"]})
        for ref, colour, label in (("oracle", "tab:green", "no noise"),
                                   *((lvl, "tab:red", f"{lvl}, every kind") for lvl in levels)):
            row = same[same["noise"] == ref]
            if not row.empty:
                ax.axhline(100 * row["success_rate"].iloc[0], color=colour, linestyle="--", label=label)
        ax.set_ylim(0, 100)
        ax.set_title(f"{task}: {method}, trained {trained}", fontsize=9)
        ax.set_xlabel(f"the one kind of {'/'.join(levels)}'s errors kept")
        ax.set_ylabel("success (%), 95 % Wilson interval")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return True


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--levels", default=",".join(LEVELS), help="noise levels, comma-separated ('' for none)")
    r.add_argument("--detector", default=None, help="also evaluate with this detector: learned:PATH")
    r.add_argument("--episodes", type=int, default=50)
    r.add_argument("--results", default=RESULTS)
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--quiet", action="store_true")
    q = sub.add_parser("report")
    q.add_argument("--results", default=RESULTS)
    q.add_argument("--out", default="leaderboard/robustness")
    args = p.parse_args()
    return run(args) if args.verb == "run" else report(args)


if __name__ == "__main__":
    sys.exit(main())
