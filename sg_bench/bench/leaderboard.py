"""Plots and the leaderboard page, rebuilt from the results log alone.

`stacked_bars` draws the paper's Figs. 3 and 5 for one task and scenario: a column per method (fixed colour per
method, Okabe-Ito colour-blind palette), the bottom segment full-task success, each higher and lighter segment
the episodes that stopped after an earlier subtask, a gray band on top for episodes with no subtask done, and
Wilson 95 % whiskers at each cumulative level. Ablations stand beside the full method. `memory_horizon` plots the
success of a task's memory-dependent subtask against the out-of-view stretch of its decisive object, per method.
`iqm_intervals` and `improvement_intervals` draw a tier's aggregate across scenarios (`sg_bench.bench.aggregate`):
the IQM per method and the probability of improvement of the scene graph over each method, with their intervals.
`build` writes the tidy tables, every plot and ``README.md``; the same results give byte-identical files
(PNG metadata without the matplotlib version, fixed fonts, sizes and order).
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from sg_bench.bench.aggregate import (  # noqa: E402
    BOOTSTRAP_REPS,
    BOOTSTRAP_SEED,
    SCORES,
    aggregate_section,
    aggregate_table,
    improvement_table,
    lead_section,
    lead_table,
    method_order,
    too_few_scenarios,
)
from sg_bench.bench.grid import METHODS, SCENARIOS, Cell  # noqa: E402
from sg_bench.bench.memory import MEMORY_PROBES  # noqa: E402
from sg_bench.bench.recipe import EARLIER, RECIPES  # noqa: E402
from sg_bench.bench.results import (  # noqa: E402
    STAGES,
    current_rows,
    read_rows,
    summarize,
    task_name,
    to_frame,
    wilson,
    write_tables,
)
from sg_bench.envs.rollout import EVAL_SEED  # noqa: E402
from sg_bench.errors import ConfigError  # noqa: E402

# One colour per method, everywhere (Okabe-Ito; experts in grays).
METHOD_COLORS = {
    "expert_privileged": "#000000", "expert_observed": "#4D4D4D", "expert_memoryless": "#8C8C8C",
    "rgb": "#E69F00", "visible_objects": "#D55E00", "ptp": "#CC79A7", "scene_graph": "#0072B2",
    "sg_no_3d": "#56B4E9", "sg_no_location": "#009E73", "oracle_state": "#F0E442",
}
NONE_DONE_COLOR = "#F2F2F2"  # the gray band of episodes with no subtask done, hatched: never a method's shade
NONE_DONE_EDGE, NONE_DONE_HATCH = "#A0A0A0", "////"
RC = {"font.family": "DejaVu Sans", "font.size": 9, "axes.spines.top": False, "axes.spines.right": False,
      "svg.hashsalt": "sg_bench", "figure.dpi": 100}
HORIZON_BINS = 5


def _lighten(color: str, amount: float) -> tuple[float, float, float]:
    rgb = np.array(matplotlib.colors.to_rgb(color))
    return tuple(rgb + (1.0 - rgb) * amount)


def stacked_bars(summary: pd.DataFrame, ax=None, title: str | None = None):
    """Stacked subtask-success bars of one task and scenario; `summary` rows come from `results.summarize`."""
    ax = ax or plt.subplots(figsize=(1.2 + 0.75 * len(summary), 3.2))[1]
    methods = method_order(summary["method"])
    by_method = {r["method"]: r for _, r in summary.iterrows()}
    names = list(summary["subtask_names"].iloc[0]) if len(summary) else []
    num = len(names)
    for x, method in enumerate(methods):
        r = by_method[method]
        reached = list(r["reached"])  # P(done >= k), k = 1..K
        color = METHOD_COLORS.get(method, "#999999")
        bottom = 0.0
        for j in range(num, 0, -1):  # full task first, then the episodes that stopped after subtask j
            height = reached[j - 1] - (reached[j] if j < num else 0.0)
            ax.bar(x, height, bottom=bottom, width=0.7, color=_lighten(color, 0.62 * (num - j) / max(num - 1, 1)),
                   edgecolor="white", linewidth=0.6)
            bottom += height
        ax.bar(x, 1.0 - bottom, bottom=bottom, width=0.7, color=NONE_DONE_COLOR, edgecolor=NONE_DONE_EDGE,
               hatch=NONE_DONE_HATCH, linewidth=0.6)
        for j in range(1, num + 1):
            lo, hi = r["reached_ci"][j - 1]
            err = [[reached[j - 1] - lo], [hi - reached[j - 1]]]
            for halo, width in (("white", 2.4), ("black", 0.8)):  # a white halo: visible on a dark bar too
                ax.errorbar(x + 0.2 * (j - num) / max(num, 1), reached[j - 1], yerr=err, color=halo,
                            linewidth=width, capsize=2 if halo == "black" else 2.6, capthick=width)
        ax.text(x, 1.02, f"n={int(r['episodes'])}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(methods)), [m.replace("_", "\n", 1) for m in methods], fontsize=7)
    for tick, method in zip(ax.get_xticklabels(), methods, strict=True):
        tick.set_color(METHOD_COLORS.get(method, "black") if method not in ("oracle_state",) else "#8a7d00")
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("fraction of episodes")
    ax.set_xlim(-0.6, max(len(methods), 1) - 0.4)
    # the swatches are shades of a learned method's own colour (the experts' are greys), as each bar is of its method's
    learned = [m for m in methods if not m.startswith("expert_")] or methods
    sample = METHOD_COLORS.get("scene_graph" if "scene_graph" in learned else learned[0], "#999999") if learned \
        else "#999999"
    handles = [Patch(color=_lighten(sample, 0.62 * (num - j) / max(num - 1, 1)),
                     label="full task" if j == num else f"stopped after {names[j - 1]}") for j in range(num, 0, -1)]
    handles.append(Patch(facecolor=NONE_DONE_COLOR, edgecolor=NONE_DONE_EDGE, hatch=NONE_DONE_HATCH,
                         label="no subtask done"))
    ax.legend(handles=handles, fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=2, frameon=False,
              title="each method's colour, darkest to lightest", title_fontsize=6)
    if title:
        ax.set_title(title)
    return ax


def _memory_success(df: pd.DataFrame) -> np.ndarray:
    out = []
    for names, success, sub in zip(df["subtask_names"], df["subtask_success"], df["memory_subtask"],
                                      strict=True):
        out.append(bool(list(success)[list(names).index(sub)]))
    return np.array(out, bool)


def horizon_edges(stretches: np.ndarray, bins: int = HORIZON_BINS) -> np.ndarray:
    """Bin edges (whole steps) at the quantiles of the out-of-view stretches of every method pooled: about as many
    episodes in each of the `bins` bins; the last edge is one past the longest stretch."""
    edges = np.round(np.quantile(stretches, np.linspace(0.0, 1.0, bins + 1)))
    edges[-1] = np.max(stretches) + 1.0
    return np.unique(edges)


def memory_horizon(df: pd.DataFrame, ax=None, title: str | None = None):
    """Success of the memory subtask vs the decisive object's out-of-view stretch (steps), one line per method,
    Wilson 95 % whiskers; `df` holds the tidy rows of one task (episodes whose object was never seen are left out)."""
    ax = ax or plt.subplots(figsize=(4.2, 3.0))[1]
    df = df[df["out_of_view_steps"].notna()]
    if len(df):
        edges = horizon_edges(df["out_of_view_steps"].to_numpy(float))
        methods = method_order(df["method"].unique())
        for i, method in enumerate(methods):
            g = df[df["method"] == method]
            stretch = g["out_of_view_steps"].to_numpy(float)
            ok = _memory_success(g)
            which = np.clip(np.digitize(stretch, edges) - 1, 0, len(edges) - 2)
            xs, ys, lo, hi = [], [], [], []
            for b in range(len(edges) - 1):
                sel = which == b
                if not sel.any():  # an empty bin breaks the line: no point is drawn across a gap
                    xs.append(np.nan)
                    ys.append(np.nan)
                    lo.append(np.nan)
                    hi.append(np.nan)
                    continue
                k, n = int(ok[sel].sum()), int(sel.sum())
                a, c = wilson(k, n)
                xs.append(0.5 * (edges[b] + edges[b + 1]) + 0.6 * (i - (len(methods) - 1) / 2))
                ys.append(k / n)
                lo.append(k / n - a)
                hi.append(c - k / n)
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", markersize=3, linewidth=1, capsize=2,
                        color=METHOD_COLORS.get(method, "#999999"), label=method)
        ax.legend(fontsize=6, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the data
        sub = df["memory_subtask"].iloc[0]
        objects = df["memory_object"].unique()
        what = objects[0].replace("+", " / ") if len(objects) == 1 else "the episode's decisive objects"
        ax.set_xlabel(f"longest out-of-view stretch (steps) of {what}")
        ax.set_ylabel(f"success of '{sub}'")
    ax.set_ylim(-0.05, 1.08)
    if title:
        ax.set_title(title)
    return ax


SCORE_MARKERS = {"success": ("o", "full"), "subtasks": ("s", "none")}  # filled: success; hollow: subtasks


def _score_legend(ax) -> None:
    """The marker key of the aggregate panels, in gray under the axes (the colours are the methods')."""
    handles = [Line2D([], [], marker=m, fillstyle=f, color="#404040", linestyle="", label=SCORES[score])
               for score, (m, f) in SCORE_MARKERS.items()]
    ax.legend(handles=handles, fontsize=6, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)


def iqm_intervals(table: pd.DataFrame, ax=None, title: str | None = None):
    """IQM per method with its 95 % interval, one row per method in its colour: filled circles for success,
    hollow squares for the fraction of subtasks completed; `table` holds one tier of `aggregate.aggregate_table`."""
    methods = method_order(table["method"].unique())
    ax = ax or plt.subplots(figsize=(4.2, 0.8 + 0.32 * len(methods)))[1]
    for k, score in enumerate(SCORES):
        marker, fill = SCORE_MARKERS[score]
        rows = {r["method"]: r for _, r in table[table["score"] == score].iterrows()}
        for y, method in enumerate(methods):
            r, color = rows[method], METHOD_COLORS.get(method, "#999999")
            ax.errorbar(r["iqm"], y + 0.18 * (k - 0.5), xerr=[[r["iqm"] - r["iqm_low"]], [r["iqm_high"] - r["iqm"]]],
                        marker=marker, fillstyle=fill, markersize=5, color=color, linewidth=1.2, capsize=2)
    ax.set_yticks(range(len(methods)), methods, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(-0.03, 1.03)
    ax.set_xlabel("IQM across scenarios (95 % interval)")
    _score_legend(ax)
    if title:
        ax.set_title(title)
    return ax


def improvement_intervals(improvements: pd.DataFrame, ax=None, title: str | None = None):
    """Probability of improvement of one method over each other, with its 95 % interval, one row per other
    method in that method's colour (markers as in `iqm_intervals`), and the 0.5 line of no lead; `improvements`
    holds one tier of `aggregate.improvement_table`."""
    others = method_order(improvements["baseline"].unique())
    ax = ax or plt.subplots(figsize=(4.2, 0.8 + 0.32 * len(others)))[1]
    ax.axvline(0.5, color="#808080", linestyle="--", linewidth=0.8)
    for k, score in enumerate(SCORES):
        marker, fill = SCORE_MARKERS[score]
        rows = {r["baseline"]: r for _, r in improvements[improvements["score"] == score].iterrows()}
        for y, other in enumerate(others):
            r = rows[other]
            ax.errorbar(r["probability"], y + 0.18 * (k - 0.5),
                        xerr=[[r["probability"] - r["low"]], [r["high"] - r["probability"]]], marker=marker,
                        fillstyle=fill, markersize=5, color=METHOD_COLORS.get(other, "#999999"), linewidth=1.2,
                        capsize=2)
    ax.set_yticks(range(len(others)), others, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(-0.03, 1.03)
    ours = improvements["method"].iloc[0] if len(improvements) else "ours"
    ax.set_xlabel(f"P({ours} > method) (95 % interval)")
    _score_legend(ax)
    if title:
        ax.set_title(title)
    return ax


def aggregate_figure(table: pd.DataFrame, improvements: pd.DataFrame, tier: str):
    """One tier's aggregate: IQM per method, and (where there are pairs) the probability of improvement."""
    panels = 2 if len(improvements) else 1
    rows = max(table["method"].nunique(), improvements["baseline"].nunique() if panels == 2 else 0)
    fig, axes = plt.subplots(1, panels, figsize=(4.4 * panels, 1.2 + 0.32 * rows), squeeze=False)
    iqm_intervals(table, ax=axes[0][0], title=f"IQM across scenarios ({tier})")
    if panels == 2:
        improvement_intervals(improvements, ax=axes[0][1], title=f"Probability of improvement ({tier})")
    fig.tight_layout()
    return fig


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None}, bbox_inches="tight")
    plt.close(fig)


def task_figure(summary: pd.DataFrame, task: str, tier: str):
    """One figure per task: a stacked-bar panel per scenario."""
    scen = sorted(summary["scenario"].unique())
    ncols = max(len(method_order(summary[summary["scenario"] == s]["method"])) for s in scen)
    fig, axes = plt.subplots(1, len(scen), figsize=(len(scen) * max(3.2, 1.0 + 0.62 * ncols), 4.0), squeeze=False)
    for ax, s in zip(axes[0], scen, strict=True):
        stacked_bars(summary[summary["scenario"] == s], ax=ax, title=f"{task} ({s}, {tier})" if s != "default"
                     else f"{task} ({tier})")
    fig.tight_layout()
    return fig


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _seeds(r) -> str:
    """The training seeds pooled in a cell; with more than one, each seed's own success (k / n) beside it, since
    the pooled interval does not hold the spread between training runs."""
    per = r.get("seed_success")
    if per is None or len(per) < 2:
        return ", ".join(map(str, r["train_seeds"])) or "-"
    return ", ".join(f"{s}: {k}/{n}" for s, k, n in per)


def _failures(r) -> str:
    """Failed episodes blamed on perception / on the policy (`sg_bench.bench.attribution`); rows logged before
    the audit existed are counted as unattributed. Where successful episodes were audited and some had a fault
    too, their count says how much a "perception" blame is worth (the base rate)."""
    text = f"{r['failed_perception']} / {r['failed_policy']}"
    text += f" ({r['failed_unattributed']} not audited)" if r["failed_unattributed"] else ""
    if r.get("successes_with_fault"):
        text += f"; faults in {r['successes_with_fault']} of {r['audited_successes']} successes too"
    if r.get("failed_grasp_logged"):
        text += f"; nothing held in {r['failed_nothing_held']} of {r['failed_grasp_logged']}"
    if r.get("failed_sim_unstable"):
        text += f"; physics unstable in {r['failed_sim_unstable']}"
    return text


def _cost(r) -> str:
    """A cell's training steps and CPU minutes (where known) and its evaluation's minutes."""
    train = r.get("train_cpu_minutes")
    steps = r.get("train_steps")
    steps = "-" if steps is None or len(steps) == 0 else ", ".join(f"{s // 1000}k" if s % 1000 == 0 else str(s)
                                                                   for s in steps)
    return f"{steps} / {'-' if train is None or pd.isna(train) else f'{train:.0f}'} / {r['eval_minutes']:.0f}"


def _table(summary: pd.DataFrame) -> list[str]:
    names = list(summary["subtask_names"].iloc[0])
    head = ["method", "episodes", "success (95 % Wilson)", *[f"reached {n}" for n in names], "no subtask",
            "failed: perception / policy", "mean steps", "ms/step env / perception / policy", "train seeds",
            "eval seeds", "cost: train steps / train CPU min / eval min", "recipe"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    by_method = {r["method"]: r for _, r in summary.iterrows()}
    for method in method_order(summary["method"]):
        r = by_method[method]
        seeds = _seeds(r)
        lo, hi = r["seed_range"]
        label = f"`{method}`" if method in METHODS else f"`{method}` (submitted)"
        cells = [label, str(int(r["episodes"])),
                 f"{_pct(r['success_rate'])} [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]",
                 *[_pct(v) for v in r["reached"]], _pct(r["none_done"]), _failures(r), f"{r['mean_steps']:.0f}",
                 f"{r['env_ms']:.2f} / {r['perception_ms']:.2f} / {r['policy_ms']:.2f}", seeds, f"{lo}-{hi}",
                 _cost(r), r["recipe"] if isinstance(r.get("recipe"), str) else "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def runtime_table(summary: pd.DataFrame) -> list[str]:
    """The paper's runtime breakdown for the cells with a scene graph: ms per step of each perception stage, the
    policy and the env, the one-off entity extraction, and perception + policy per episode (mean steps)."""
    st = summary[summary["detect_ms"].notna()] if "detect_ms" in summary else summary.iloc[:0]
    if st.empty:
        return []
    head = ["method", "scenario", "entity extraction, once (ms)", "detect", "associate", "features", "assemble",
            "policy", "env", "perception + policy per episode (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for _, r in st.sort_values(["scenario", "method"], key=lambda c: c.map(str)).iterrows():
        per_ep = (r["perception_ms"] + r["policy_ms"]) * r["mean_steps"] / 1e3
        lines.append("| " + " | ".join([f"`{r['method']}`", r["scenario"], f"{r['entity_extraction_ms']:.2f}",
                                        *[f"{r[c]:.2f}" for c in (*(f"{s}_ms" for s in STAGES), "policy_ms", "env_ms")],
                                        f"{per_ep:.2f}"]) + " |")
    return lines


def task_tables(results) -> list[str]:
    """The markdown tables of the current rows of the results log(s) `results`, one per tier, task and scenario."""
    rows, _ = current_rows(read_rows([results] if isinstance(results, (str, Path)) else results))
    summary = summarize(to_frame(rows))
    lines = []
    for (tier, task, scen), st in summary.groupby(["tier", "task", "scenario"], sort=True):
        lines += ["", f"{task}{'' if scen == 'default' else f' ({scen})'}, tier {tier}:", "", *_table(st)]
    return lines


def missing_cells(summary: pd.DataFrame, tier: str) -> dict[str, list[str]]:
    """Per task and scenario, the methods of the grid with no results at `tier`, for the tasks that have results
    at that tier (a page of one task's results lists no other task as missing)."""
    have = {(r["task"], r["scenario"], r["method"]) for _, r in summary.iterrows() if r["tier"] == tier}
    tasks = {task for task, _, _ in have}
    out: dict[str, list[str]] = {}
    for env_id, scenarios in SCENARIOS.items():
        if task_name(env_id) not in tasks:
            continue
        for kwargs in scenarios:
            cell = Cell(env_id, METHODS[0], tier, 0, tuple(sorted(kwargs.items())))
            miss = [m for m in METHODS if (cell.task, cell.scenario, m) not in have]
            if miss:
                label = cell.task if cell.scenario == "default" else f"{cell.task} ({cell.scenario})"
                out[label] = miss
    return out


def demo_stores(td: pd.DataFrame) -> list[str]:
    """Which collection of the demo store (dataset fingerprint) each learned cell of one task was trained on:
    a store collected again elsewhere can differ, so methods compared on different ones are said to be."""
    td = td[td["dataset_fingerprint"].notna()]
    if td.empty:
        return []
    lines = ["Demo stores the learned methods were trained on (dataset fingerprint: methods):", ""]
    for (scen, fp), g in td.groupby(["scenario", "dataset_fingerprint"], sort=True):
        where = "" if scen == "default" else f"{scen}, "
        lines.append(f"- {where}`{fp}`: {', '.join(f'`{m}`' for m in method_order(g['method'].unique()))}")
    return [*lines, ""]


def submitted_policies(df: pd.DataFrame) -> list[str]:
    """One line per submitted method: where its policy came from (source, file hash or package version, kwargs)."""
    seen: dict[tuple, str] = {}
    for _, r in df.iterrows():
        policy = r.get("submitted")
        if not isinstance(policy, dict):
            continue
        ident = policy.get("sha256") or policy.get("version")
        kwargs = policy.get("kwargs") or {}
        text = (f"- `{r['method']}`: `{policy.get('source')}` ({'sha256 ' if policy.get('sha256') else 'version '}"
                f"`{ident}`" + (f", kwargs `{kwargs}`" if kwargs else "") + f"), {policy.get('observation', {})}")
        seen[(r["method"], policy.get("source"), ident)] = text
    return sorted(seen.values())


def readme(df: pd.DataFrame, summary: pd.DataFrame, plots: dict[tuple[str, str], list[str]], sources: list[str],
           superseded: dict[tuple, int] | None = None, aggregate: pd.DataFrame | None = None,
           improvements: pd.DataFrame | None = None, reps: int = BOOTSTRAP_REPS,
           leads: pd.DataFrame | None = None) -> str:
    """The leaderboard page (markdown) from the tidy rows and their summary; `aggregate` and `improvements`
    (from `aggregate.aggregate_table` and `aggregate.improvement_table`, bootstrapped with `reps` replicates) give
    each tier's aggregate section, its plot under `plots[(tier, "aggregate")]`; `leads` (`aggregate.lead_table`)
    where the scene graph beats its baselines."""
    lines = [*_readme_intro(df, sources), *_readme_commands(df, superseded), *_readme_submitted(df),
             *_readme_provenance(df)]
    for tier in sorted(summary["tier"].unique()):
        lines += _readme_tier(df, summary, tier, plots, aggregate, improvements, reps, leads)
    return "\n".join(lines).rstrip() + "\n"


def _readme_intro(df: pd.DataFrame, sources: list[str]) -> list[str]:
    """The page's title and how to read it."""
    return ["# sg_bench leaderboard", "",
            f"Rebuilt by `sg-bench leaderboard` from {', '.join(f'`{s}`' for s in sources)} alone "
            f"({len(df)} episodes); every number below is computed from those rows. Do not edit by hand.", "",
            f"Each row of the results is one evaluation episode (seeds {EVAL_SEED} + k, the same for every method, "
            "disjoint from the training demos' seeds 0, 1, ...). Columns `reached <subtask>` give the fraction of "
            "episodes that completed the subtasks in order up to that one; success is the last. Intervals are "
            "Wilson 95 %. `failed: perception / policy` splits the failed episodes of a graph policy by "
            "`sg_bench.bench.attribution` (perception: an instructed entity never detected, an identity swap against "
            "the simulator's instance ids, or a compact object's centroid more than 5 cm off; otherwise policy; where "
            "successful episodes had such a fault too, the column says how many, the base rate to read the blame "
            "against; `nothing held in` counts the failed episodes whose gripper never took hold of a task object, "
            "from rows that record it; `physics unstable in` counts episodes the env truncated because MuJoCo "
            "reset a diverging simulation); a "
            "policy without a perception stage has only policy failures. `cost` gives a learned cell's training "
            "steps (a tier's budget can follow the store, so the same tier trains longer on longer demos), the "
            "training CPU minutes of its checkpoints and the evaluation's minutes. `recipe` says whether a learned "
            "cell was trained with the config its tier trains now (`sg_bench.bench.recipe`): *current*; *earlier* "
            "(another preset, budget or task rule: the cell predates a change of the tier's recipe, and compares "
            "with current cells only with that said); *unverified* (all but the training length agrees; its rows "
            "predate the record of the store's size the length follows from). "
            "Times are mean milliseconds per step on "
            "the machine named below; they depend on its load "
            "(compare them within one run, not against `benchmarks/`).", ""]


def _readme_commands(df: pd.DataFrame, superseded: dict[tuple, int] | None) -> list[str]:
    """The commands behind the rows, then the superseded rows left out, cell by cell."""
    lines = ["## Commands that produced these results", ""]
    lines += [f"- `{cmd}`" for cmd in sorted(set(df["command"].dropna()))]
    if superseded:
        lines += ["", f"Superseded rows ({sum(superseded.values())}, kept in the log, not counted): cells evaluated "
                  "again under a newer config hash (retrained or moved checkpoint, changed recipe) count only their "
                  "newest configuration:", ""]
        for (task, scen, method, tier, seed), n in sorted(superseded.items(), key=str):
            where = task if scen == "default" else f"{task} ({scen})"
            lines.append(f"- {tier} {where} `{method}`{'' if seed is None else f' seed {seed}'}: {n} episodes")
    return lines


def _readme_submitted(df: pd.DataFrame) -> list[str]:
    """Where each submitted policy came from (nothing when there is none)."""
    submitted = submitted_policies(df)
    if not submitted:
        return []
    return ["", "Submitted policies (evaluated with `sg-bench evaluate --policy`, on the same seeds and probes as "
            "every row; marked `(submitted)` in the tables):", "", *submitted]


def _readme_provenance(df: pd.DataFrame) -> list[str]:
    """Episodes per git commit, modified tracked files and machine."""
    prov = df.assign(dirty=df["git_dirty"].fillna(False).astype(bool)).groupby(
        ["git_commit", "dirty", "machine"]).size().reset_index(name="episodes")
    lines = ["", "Provenance (git commit at the episode's run; whether tracked files differed from it; machine; "
             "episodes):", ""]
    for _, p in prov.iterrows():
        lines.append(f"- `{p['git_commit'][:12]}`{' (modified tracked files)' if p['dirty'] else ''} on "
                     f"`{p['machine']}`: {p['episodes']}")
    return lines


def _task_rank(task: str) -> int:
    """Where `task` comes on the page: the order of `grid.SCENARIOS`, tasks not in it last."""
    order = [task_name(e) for e in SCENARIOS]
    return order.index(task) if task in order else 99


def recipe_counts(st: pd.DataFrame) -> list[str]:
    """How many of a tier's learned cells were trained under its current recipe (nothing: no learned cell)."""
    recipes = [r for r in st.get("recipe", []) if isinstance(r, str)]
    if not recipes:
        return []
    counts = {r: recipes.count(r) for r in RECIPES if r in recipes}
    return ["", f"Of its {len(recipes)} learned cells, " + ", ".join(f"{n} {r}" for r, n in counts.items())
            + " (the tables' `recipe` column). The aggregate counts every cell, whatever its recipe."]


def cost_summary(st: pd.DataFrame) -> list[str]:
    """What a tier's committed cells cost: the learned cells' training CPU hours (over those that record them), every
    cell's evaluation hours, and the dearest learned cell per training seed (training CPU plus evaluation)."""
    learned = st[st["train_seeds"].map(lambda s: len(s) > 0)] if "train_seeds" in st else st.iloc[:0]
    if learned.empty:
        return []
    known = learned[learned["train_cpu_minutes"].notna()]
    train_h = known["train_cpu_minutes"].sum() / 60
    cost = (known["train_cpu_minutes"] + known["eval_minutes"]) / known["train_seeds"].map(len)
    line = (f"What these cells cost: training {train_h:.1f} CPU hours over the {len(known)} of {len(learned)} learned "
            f"cells that record it, evaluation {st['eval_minutes'].sum() / 60:.1f} hours over all {len(st)} cells "
            "(in-training evaluations not included; each run's `evals.csv` has them)")
    if not known.empty:
        r = known.loc[cost.idxmax()]
        label = r["task"] if r["scenario"] == "default" else f"{r['task']} ({r['scenario']})"
        line += (f"; the dearest learned cell, {label} `{r['method']}`, {cost.max() / 60:.1f} hours per training seed "
                 "(its training and evaluation)")
    return ["", line + "."]


def _readme_tier(df: pd.DataFrame, summary: pd.DataFrame, tier: str, plots: dict[tuple[str, str], list[str]],
                 aggregate: pd.DataFrame | None, improvements: pd.DataFrame | None, reps: int,
                 leads: pd.DataFrame | None = None) -> list[str]:
    """One tier's section: where the scene graph leads, its aggregate, a subsection per task, then the cells it
    still lacks."""
    st = summary[summary["tier"] == tier]
    lines = ["", f"## Tier `{tier}`", *recipe_counts(st), *cost_summary(st)]
    if leads is not None and improvements is not None:
        section = lead_section(leads, improvements, tier)
        if section:
            lines += ["", "### Where the scene graph leads", "", *section]
    if aggregate is not None:
        section = aggregate_section(aggregate, improvements, tier, reps=reps, too_few=too_few_scenarios(df, tier))
        if section:
            lines += ["", "### Aggregate across scenarios", ""]
            lines += [f"![{tier} aggregate]({path})" for path in plots.get((tier, "aggregate"), [])]
            lines += ["", *section]
    for task in sorted(st["task"].unique(), key=_task_rank):
        lines += _readme_task(df[(df["tier"] == tier) & (df["task"] == task)], st[st["task"] == task], tier, task,
                              plots)
    miss = missing_cells(summary, tier)
    lines += [f"### Cells still missing at tier `{tier}`", ""]
    if miss:
        lines += [f"- {label}: {', '.join(f'`{m}`' for m in methods)}" for label, methods in miss.items()]
    else:
        lines.append("None.")
    rerun = cells_to_rerun(st)
    if rerun:
        lines += ["", f"### Cells of an earlier recipe at tier `{tier}`", "",
                  f"Trained before a change of the tier's recipe (`recipe` earlier); `sg-bench sweep --tier {tier} "
                  "--tasks TASK --methods ...` trains them again:", "",
                  *[f"- {label}: {', '.join(f'`{m}`' for m in methods)}" for label, methods in rerun.items()]]
    return lines


def cells_to_rerun(st: pd.DataFrame) -> dict[str, list[str]]:
    """The methods per scenario label (in page order) whose cell is of an earlier recipe."""
    if "recipe" not in st:
        return {}
    old = st[st["recipe"] == EARLIER]
    out = {}
    for (task, scen), g in sorted(old.groupby(["task", "scenario"]), key=lambda kv: (_task_rank(kv[0][0]), kv[0])):
        out[task if scen == "default" else f"{task} ({scen})"] = method_order(g["method"].unique())
    return out


def _readme_task(td: pd.DataFrame, tt: pd.DataFrame, tier: str, task: str,
                 plots: dict[tuple[str, str], list[str]]) -> list[str]:
    """One task's subsection of a tier from its rows `td` and summary `tt`: memory probe, plots, a table per
    scenario, demo stores and runtime."""
    lines = ["", f"### {task}", ""]
    probe = MEMORY_PROBES.get(task)
    if probe:
        lines += [f"Memory probe: `{probe.subtask}` ({probe.why}). The horizon plot bins episodes by the "
                  "longest stretch the task's decisive objects were out of every camera's view before that "
                  "subtask completed; in an episode that never completes it the stretch runs to the end, so "
                  "long stretches are partly a consequence of failing, not only a cause.", ""]
    for path in plots.get((tier, task), []):
        lines += [f"![{task}]({path})", ""]
    for scen in sorted(tt["scenario"].unique()):
        if scen != "default":
            lines += [f"**{scen}**", ""]
        lines += [*_table(tt[tt["scenario"] == scen]), ""]
    lines += demo_stores(td)
    runtime = runtime_table(tt)
    if runtime:
        lines += ["Runtime per component (mean ms per step on the evaluation machine; the scene graph's "
                  "stages as in the paper's runtime section):", "", *runtime, ""]
    return lines


def with_curve_costs(summary: pd.DataFrame, curves: Path) -> pd.DataFrame:
    """`summary` with the training CPU minutes its rows do not hold taken from the learning curves of the cells'
    own runs (`benchmarks/learning_curves.py`: each current run's CPU minutes at its last evaluation, summed over
    the cell's training seeds); ``train_cpu_from`` says where each figure came from."""
    out = summary.copy()
    out["train_cpu_from"] = ["rows" if pd.notna(v) else None for v in out["train_cpu_minutes"]]
    if not curves.exists():
        return out
    c = pd.read_csv(curves)
    c = c[c["current"].astype(bool)]
    last = c.sort_values("step").groupby(["tier", "task", "scenario", "method", "seed"])["cpu_minutes"].last()
    for i, r in out.iterrows():
        if pd.notna(r["train_cpu_minutes"]) or not r["train_seeds"]:
            continue
        label = "default" if r["scenario"] == "default" else r["scenario"].replace("=", "")
        got = [last.get((r["tier"], r["task"], label, r["method"], s)) for s in r["train_seeds"]]
        if all(v is not None for v in got):
            out.at[i, "train_cpu_minutes"] = float(sum(got))
            out.at[i, "train_cpu_from"] = "learning curves"
    return out


def build(results: list[str | Path], out_dir: str | Path, reps: int = BOOTSTRAP_REPS) -> dict[str, list[Path]]:
    """Rebuild the tables, every plot and README.md in `out_dir` from the results logs `results`; the aggregate
    intervals use `reps` bootstrap replicates (seed `aggregate.BOOTSTRAP_SEED`)."""
    out_dir = Path(out_dir)
    rows = read_rows(results)
    if not rows:
        raise ConfigError(f"no result rows in {[str(r) for r in results]}: run `sg-bench evaluate` or "
                          "`sg-bench sweep` first")
    rows, superseded = current_rows(rows)
    df = to_frame(rows)
    summary = with_curve_costs(summarize(df), out_dir / "learning_curves" / "curves.csv")
    written = {"tables": write_tables(df, out_dir)}
    flat = summary.copy()
    for col in ("subtask_names", "reached", "reached_ci", "train_seeds", "seed_success", "seed_range", "commits",
                "commands", "train_steps"):
        flat[col] = [json.dumps(list(v)) for v in flat[col]]
    flat.to_csv(out_dir / "summary.csv", index=False, lineterminator="\n", float_format="%.6f")
    written["tables"].append(out_dir / "summary.csv")
    aggregate = aggregate_table(df, reps=reps, seed=BOOTSTRAP_SEED)
    improvements = improvement_table(df, reps=reps, seed=BOOTSTRAP_SEED)
    leads = lead_table(summary, reps=reps, seed=BOOTSTRAP_SEED)
    for frame, name in ((aggregate, "aggregate.csv"), (improvements, "aggregate_improvement.csv"),
                        (leads, "leads.csv")):
        frame.to_csv(out_dir / name, index=False, lineterminator="\n", float_format="%.6f")
        written["tables"].append(out_dir / name)
    plots: dict[tuple[str, str], list[str]] = {}
    written["plots"] = []
    with plt.rc_context(RC):
        for (tier, task), st in summary.groupby(["tier", "task"], sort=True):
            rel = [f"plots/{tier}_{task}.png"]
            _save(task_figure(st, task, tier), out_dir / rel[0])
            td = df[(df["tier"] == tier) & (df["task"] == task)]
            if td["out_of_view_steps"].notna().any():
                fig, ax = plt.subplots(figsize=(5.6, 3.0))  # room for the legend beside the axes
                memory_horizon(td, ax=ax, title=f"{task}: memory horizon ({tier})")
                fig.tight_layout()
                rel.append(f"plots/{tier}_{task}_memory.png")
                _save(fig, out_dir / rel[-1])
            plots[(tier, task)] = rel
            written["plots"] += [out_dir / p for p in rel]
        for tier in sorted(aggregate["tier"].unique()):
            rel = f"plots/{tier}_aggregate.png"
            _save(aggregate_figure(aggregate[aggregate["tier"] == tier], improvements[improvements["tier"] == tier],
                                   tier), out_dir / rel)
            plots[(tier, "aggregate")] = [rel]
            written["plots"].append(out_dir / rel)
    sources = sorted({Path(r).name for r in results})
    (out_dir / "README.md").write_text(readme(df, summary, plots, sources, superseded, aggregate,
                                                         improvements, reps, leads))
    written["readme"] = [out_dir / "README.md"]
    return written


__all__ = ["METHOD_COLORS", "aggregate_figure", "build", "improvement_intervals", "iqm_intervals", "memory_horizon",
           "missing_cells", "readme", "runtime_table", "stacked_bars", "task_tables"]
