"""Scores aggregated across scenarios the way rliable does (Agarwal et al., NeurIPS 2021).

A method's score matrix at a tier holds one score per training run and scenario (runs x scenarios, ``N, M``):
the success rate of the run's cell, or the mean fraction of its subtasks completed. Every scenario of a matrix
holds the same number of runs, the fewest the method has on any of its scenarios (the lowest training seeds);
the seeds beyond that are listed as left out.

- The interquartile mean (IQM, `rliable.metrics.aggregate_iqm`) is the mean of the middle 50 % of all the
  matrix's scores: a few scenarios at the floor or the ceiling move it less than they move the mean.
- The probability of improvement of X over Y (`rliable.metrics.probability_of_improvement`) is, per scenario,
  P(X > Y) + 0.5 P(X = Y) over the pairs of X's and Y's runs, averaged over the scenarios both have results on.

A method enters a tier's aggregate with results on at least `MIN_SCENARIOS` scenarios: on one, there is nothing
to aggregate across (its bootstrap draws the one scenario every time). The page lists the methods left out, whose
cells stay in the task tables (a policy submitted on one task, for example).

Intervals are percentile 95 % intervals of a stratified bootstrap with a fixed seed. Each replicate draws the
scenarios with replacement (rliable's ``task_bootstrap``) and, within each drawn scenario, the runs with
replacement; a pairwise figure draws the same scenarios for both methods and their runs independently. With one
run per scenario the within-scenario draw changes nothing, so the interval reflects scenario variation only
(neither training seeds nor the sampling of a cell's evaluation episodes).

The replicates follow rliable's `StratifiedBootstrap` scheme with a seeded generator, evaluated in one vectorised
pass (`iqm_batch`, `improvement_batch`, checked against rliable's functions by the tests), rather than through
`rliable.library.get_interval_estimates`: that needs ``arch < 8``, which does not import beside pandas 3, and it
draws from numpy's global random state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from rliable import metrics
from scipy.stats import trim_mean

from sg_bench.bench.grid import EXPERT_METHODS, METHODS
from sg_bench.bench.recipe import EARLIER, UNVERIFIED, worst
from sg_bench.errors import ConfigError

OURS = "scene_graph"
SCORES = {"success": "success rate", "subtasks": "fraction of subtasks completed"}
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
MIN_SCENARIOS = 2
"""The fewest scenarios a method needs results on to enter a tier's aggregate."""
CONFIDENCE = 0.95


def scenario_label(task: str, scenario: str) -> str:
    """``PineappleBowl`` or ``CleanTable (num_toys=2)``."""
    return task if scenario == "default" else f"{task} ({scenario})"


def method_order(methods) -> list[str]:
    """`methods` in the grid's order (experts, baselines, ours, ablations), others after it by name."""
    known = [m for m in METHODS if m in set(methods)]
    return known + sorted(set(methods) - set(known))


@dataclass(frozen=True)
class ScoreMatrix:
    """One method's scores at one tier: ``scores[r, s]`` is run r's score on ``scenarios[s]`` (shape N, M)."""

    method: str
    scenarios: tuple[str, ...]
    scores: np.ndarray
    left_out: tuple[str, ...] = ()
    """The cells (scenario and training seed) beyond the runs every scenario of the method has."""

    @property
    def runs(self) -> int:
        return int(self.scores.shape[0])

    def restrict(self, scenarios: tuple[str, ...]) -> ScoreMatrix:
        """The columns of `scenarios`, in their order."""
        missing = [s for s in scenarios if s not in self.scenarios]
        if missing:
            raise ConfigError(f"{self.method} has no results on {missing}; it has {list(self.scenarios)}")
        cols = [self.scenarios.index(s) for s in scenarios]
        return ScoreMatrix(self.method, tuple(scenarios), self.scores[:, cols], self.left_out)


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its bootstrap interval."""

    point: float
    low: float
    high: float


def cell_scores(df: pd.DataFrame, score: str = "success") -> pd.DataFrame:
    """One row per (tier, scenario label, method, training seed) of the tidy rows `df`, with its `score`
    (``success``: success rate; ``subtasks``: mean fraction of subtasks completed). Expert rows have no training
    seed: their cell is one run."""
    if score not in SCORES:
        raise ConfigError(f"unknown score {score!r}; choose one of {sorted(SCORES)}")
    value = (df["success"].astype(float) if score == "success"
             else df["subtasks_completed"].astype(float) / df["num_subtasks"].astype(float))
    labels = [scenario_label(t, s) for t, s in zip(df["task"], df["scenario"], strict=True)]
    cells = df.assign(value=value, label=labels)
    out = (cells.groupby(["tier", "label", "method", "train_seed"], dropna=False, sort=True)["value"].mean()
           .reset_index().rename(columns={"label": "scenario", "value": "score"}))
    return out


def score_matrices(df: pd.DataFrame, tier: str, score: str = "success") -> dict[str, ScoreMatrix]:
    """Per method with results at `tier`, its score matrix (see the module docstring)."""
    cells = cell_scores(df[df["tier"] == tier], score)
    out = {}
    for method, g in cells.groupby("method", sort=True):
        per = {s: h.sort_values("train_seed", na_position="first") for s, h in g.groupby("scenario", sort=True)}
        runs = min(len(h) for h in per.values())
        left = tuple(f"{s} seed {seed}" for s, h in per.items() for seed in h["train_seed"].iloc[runs:])
        scores = np.stack([h["score"].to_numpy(float)[:runs] for h in per.values()], axis=1)
        out[method] = ScoreMatrix(method, tuple(per), scores, left)
    return out


def too_few_scenarios(df: pd.DataFrame, tier: str) -> dict[str, int]:
    """The methods with results at `tier` on fewer than `MIN_SCENARIOS` scenarios, and on how many: left out of
    the tier's aggregate."""
    mats = score_matrices(df, tier)
    return {m: len(mats[m].scenarios) for m in method_order(mats) if len(mats[m].scenarios) < MIN_SCENARIOS}


def iqm_batch(samples: np.ndarray) -> np.ndarray:
    """`metrics.aggregate_iqm` of each replicate: samples (R, N, M) -> (R,)."""
    return trim_mean(samples.reshape(len(samples), -1), proportiontocut=0.25, axis=1)


def improvement_batch(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """`metrics.probability_of_improvement` of each replicate: x (R, Nx, M), y (R, Ny, M) -> (R,)."""
    a, b = x[:, :, None, :], y[:, None, :, :]
    per_scenario = (a > b).mean(axis=(1, 2)) + 0.5 * (a == b).mean(axis=(1, 2))  # (R, M)
    return per_scenario.mean(axis=1)


def bootstrap(statistic, matrices: list[np.ndarray], reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED,
              over_scenarios: bool = True, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Percentile interval of `statistic` (replicates (R, N, M), ... -> (R,)) under the stratified bootstrap of
    `matrices` (each N_i x M, the same M scenarios in the same order)."""
    if reps < 1:
        raise ConfigError(f"the bootstrap needs at least one replicate (reps >= 1), got {reps}")
    num = matrices[0].shape[1]
    if any(m.shape[1] != num for m in matrices) or num == 0:
        raise ConfigError(f"matrices of a bootstrap need the same scenarios, at least one: shapes "
                          f"{[m.shape for m in matrices]}")
    rng = np.random.default_rng(seed)
    cols = rng.integers(num, size=(reps, 1, num)) if over_scenarios else np.arange(num)[None, None, :]
    samples = [m[rng.integers(m.shape[0], size=(reps, *m.shape)), cols] for m in matrices]
    values = statistic(*samples)
    low, high = np.percentile(values, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(low), float(high)


def iqm(matrix: ScoreMatrix, **bootstrap_kwargs) -> Estimate:
    """IQM of `matrix` with its interval (`bootstrap_kwargs`: reps, seed, over_scenarios, confidence)."""
    low, high = bootstrap(iqm_batch, [matrix.scores], **bootstrap_kwargs)
    return Estimate(float(metrics.aggregate_iqm(matrix.scores)), low, high)


def improvement(x: ScoreMatrix, y: ScoreMatrix, **bootstrap_kwargs) -> tuple[Estimate, tuple[str, ...]]:
    """Probability that `x` improves on `y`, over the scenarios both have, with its interval; and those
    scenarios."""
    common = tuple(s for s in x.scenarios if s in y.scenarios)
    if not common:
        raise ConfigError(f"{x.method} and {y.method} share no scenario ({list(x.scenarios)} vs "
                          f"{list(y.scenarios)}): evaluate both on one first")
    a, b = x.restrict(common).scores, y.restrict(common).scores
    low, high = bootstrap(improvement_batch, [a, b], **bootstrap_kwargs)
    return Estimate(float(metrics.probability_of_improvement(a, b)), low, high), common


def aggregate_table(df: pd.DataFrame, **bootstrap_kwargs) -> pd.DataFrame:
    """Per tier, score and method: scenarios, runs per scenario, IQM with its interval, mean, left-out cells."""
    out = []
    for tier in sorted(df["tier"].unique()):
        for score in SCORES:
            mats = score_matrices(df, tier, score)
            for method in method_order(mats):
                m = mats[method]
                if len(m.scenarios) < MIN_SCENARIOS:
                    continue
                est = iqm(m, **bootstrap_kwargs)
                out.append({"tier": tier, "score": score, "method": method, "scenarios": len(m.scenarios),
                            "runs": m.runs, "iqm": est.point, "iqm_low": est.low, "iqm_high": est.high,
                            "mean": float(metrics.aggregate_mean(m.scores)), "left_out": "; ".join(m.left_out)})
    return pd.DataFrame(out, columns=["tier", "score", "method", "scenarios", "runs", "iqm", "iqm_low", "iqm_high",
                                      "mean", "left_out"])


def improvement_table(df: pd.DataFrame, ours: str = OURS, **bootstrap_kwargs) -> pd.DataFrame:
    """Per tier and score, the probability of improvement of `ours` over every other non-expert method with a
    scenario in common, on the scenarios both have (how many, and the runs of each, beside it)."""
    out = []
    for tier in sorted(df["tier"].unique()):
        for score in SCORES:
            mats = score_matrices(df, tier, score)
            if ours not in mats:
                continue
            for other in method_order(mats):
                shared = set(mats[ours].scenarios) & set(mats[other].scenarios)
                if (other == ours or other in EXPERT_METHODS or not shared
                        or min(len(mats[ours].scenarios), len(mats[other].scenarios)) < MIN_SCENARIOS):
                    continue
                est, common = improvement(mats[ours], mats[other], **bootstrap_kwargs)
                out.append({"tier": tier, "score": score, "method": ours, "baseline": other,
                            "scenarios": len(common), "runs": mats[ours].runs, "baseline_runs": mats[other].runs,
                            "probability": est.point, "low": est.low, "high": est.high,
                            "excluded": "; ".join(s for s in (*mats[ours].scenarios, *mats[other].scenarios)
                                                  if s not in common)})
    return pd.DataFrame(out, columns=["tier", "score", "method", "baseline", "scenarios", "runs", "baseline_runs",
                                      "probability", "low", "high", "excluded"])


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _ci(point: float, low: float, high: float, fmt) -> str:
    return f"{fmt(point)} [{fmt(low)}, {fmt(high)}]"


def aggregate_section(table: pd.DataFrame, improvements: pd.DataFrame, tier: str, reps: int = BOOTSTRAP_REPS,
                      seed: int = BOOTSTRAP_SEED, over_scenarios: bool = True,
                      too_few: dict[str, int] | None = None) -> list[str]:
    """The markdown of one tier's aggregate: how to read it, the IQM table and the probability-of-improvement
    table (`table` and `improvements` from `aggregate_table` and `improvement_table`; `too_few` from
    `too_few_scenarios`, the methods left out)."""
    t = table[table["tier"] == tier]
    if t.empty:
        return []
    out = ["", f"Not in the aggregate (results on fewer than {MIN_SCENARIOS} scenarios; their cells are in the "
           "task tables): " + "; ".join(f"`{m}` ({n} scenario{'s' if n != 1 else ''})"
                                       for m, n in too_few.items()) + "."] if too_few else []
    by = {(r["score"], r["method"]): r for _, r in t.iterrows()}
    methods = method_order(t["method"].unique())
    single = [m for m in methods if by[("success", m)]["runs"] == 1]
    draw = ("scenarios drawn with replacement and, within each, training runs" if over_scenarios
            else "training runs drawn with replacement within each scenario")
    lines = ["Each method's score matrix holds, per scenario, the success rate (and the mean fraction of subtasks "
             "completed) of each training run's cell. IQM: the mean of the middle 50 % of all its run x scenario "
             "scores (rliable's `aggregate_iqm`), less moved by scenarios at the floor or the ceiling than the mean "
             "(the plain mean over scenarios) is. Intervals: percentile 95 % of a stratified bootstrap, "
             f"{reps} replicates with seed {seed}, {draw}. An IQM rests on the scenarios and runs beside it; IQMs "
             "over different scenario sets are not comparable, the probability of improvement below is.", ""]
    if len(single) == len(methods):
        lines += ["**One training run per scenario** for every method here: the intervals reflect the variation "
                  "between scenarios only, not between training seeds nor the sampling of a cell's episodes.", ""]
    elif single:
        lines += [f"**One training run per scenario** for {', '.join(f'`{m}`' for m in single)}: their intervals "
                  "reflect the variation between scenarios only, not between training seeds.", ""]
    head = ["method", "scenarios", "runs", "success IQM [95 % CI]", "success mean", "subtasks IQM [95 % CI]",
            "subtasks mean"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for m in methods:
        s, f = by[("success", m)], by[("subtasks", m)]
        lines.append("| " + " | ".join([f"`{m}`", str(s["scenarios"]), str(s["runs"]),
                                        _ci(s["iqm"], s["iqm_low"], s["iqm_high"], _pct), _pct(s["mean"]),
                                        _ci(f["iqm"], f["iqm_low"], f["iqm_high"], _pct), _pct(f["mean"])]) + " |")
    left = [f"`{m}`: {by[('success', m)]['left_out']}" for m in methods if by[("success", m)]["left_out"]]
    if left:
        lines += ["", "Left out to keep the same runs in every scenario of a method (its fewest; the lowest "
                  f"training seeds are kept): {'; '.join(left)}."]
    imp = improvements[improvements["tier"] == tier]
    if imp.empty:
        return lines + out
    ours = imp["method"].iloc[0]
    lines += ["", f"Probability of improvement of `{ours}` over each method: per scenario both have results on, "
              f"the chance that a run of `{ours}` scores above a run of the other (ties count half), averaged over "
              "those scenarios (rliable's `probability_of_improvement`). Above 0.5 with the whole interval above "
              "0.5: a lead that holds across scenarios; an interval across 0.5: no lead shown.", ""]
    head = ["over", "scenarios", f"runs `{ours}` / other", "P(improvement), success [95 % CI]",
            "P(improvement), subtasks [95 % CI]"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    pairs = {(r["score"], r["baseline"]): r for _, r in imp.iterrows()}
    excluded = []
    for other in method_order(imp["baseline"].unique()):
        s, f = pairs[("success", other)], pairs[("subtasks", other)]
        lines.append("| " + " | ".join([f"`{other}`", str(s["scenarios"]), f"{s['runs']} / {s['baseline_runs']}",
                                        _ci(s["probability"], s["low"], s["high"], lambda v: f"{v:.2f}"),
                                        _ci(f["probability"], f["low"], f["high"], lambda v: f"{v:.2f}")]) + " |")
        if s["excluded"]:
            excluded.append(f"`{other}`: {s['excluded']}")
    if excluded:
        lines += ["", f"Scenarios left out of a comparison (results for one method only): {'; '.join(excluded)}."]
    return lines + out


LEAD_BASELINES = ("visible_objects", "rgb")
"""The methods the scene graph's per-scenario lead is read against: memory without the graph, and the camera."""


def verdict(low: float, high: float, other_low: float, other_high: float) -> str:
    """``leads`` when the whole interval (low, high) lies above the other's, ``trails`` when below, else
    ``no difference shown``."""
    if low > other_high:
        return "leads"
    if high < other_low:
        return "trails"
    return "no difference shown"


def cell_interval(seed_success, low: float, high: float, reps: int = BOOTSTRAP_REPS,
                  seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """A cell's 95 % success interval for comparing it with another: the Wilson interval (`low`, `high`) of its
    pooled episodes, widened, when it has two or more training runs (`seed_success`: [training seed, successes,
    episodes] each), to the percentile interval of a two-stage bootstrap: the runs drawn with replacement, then
    each drawn run's episodes (its successes redrawn from its own rate). Runs that disagree widen it, which the
    pooled interval alone would hide."""
    runs = np.array([[k, n] for _, k, n in (seed_success or [])], float).reshape(-1, 2)
    if len(runs) < 2:
        return low, high
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(runs), size=(reps, len(runs)))
    n = runs[pick, 1]
    k = rng.binomial(n.astype(np.int64), runs[pick, 0] / n)
    rates = k.sum(axis=1) / n.sum(axis=1)
    b_low, b_high = np.percentile(rates, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)])
    return min(low, float(b_low)), max(high, float(b_high))


def lead_table(summary: pd.DataFrame, ours: str = OURS, baselines: tuple[str, ...] = LEAD_BASELINES,
               reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED) -> pd.DataFrame:
    """Per tier, scenario and baseline both have a cell on: `ours`' success and the baseline's with their 95 %
    intervals (`cell_interval`: Wilson over the pooled episodes, widened by the spread of a cell's training runs)
    and the `verdict` of the two intervals."""
    rows = []
    cells = {(r["tier"], r["task"], r["scenario"], r["method"]): r for _, r in summary.iterrows()}

    def interval(r):
        return cell_interval(r.get("seed_success"), r["ci_low"], r["ci_high"], reps, seed)

    for (tier, task, scenario, method), r in sorted(cells.items()):
        if method != ours:
            continue
        for other in baselines:
            b = cells.get((tier, task, scenario, other))
            if b is None:
                continue
            (low, high), (b_low, b_high) = interval(r), interval(b)
            rows.append({"tier": tier, "task": task, "scenario": scenario, "baseline": other,
                         "success": r["success_rate"], "low": low, "high": high, "episodes": int(r["episodes"]),
                         "runs": max(len(r.get("seed_success") or []), 1), "baseline_success": b["success_rate"],
                         "baseline_low": b_low, "baseline_high": b_high, "baseline_episodes": int(b["episodes"]),
                         "baseline_runs": max(len(b.get("seed_success") or []), 1),
                         "verdict": verdict(low, high, b_low, b_high),
                         "recipe": worst([r.get("recipe"), b.get("recipe")])})
    columns = ["tier", "task", "scenario", "baseline", "success", "low", "high", "episodes", "runs",
               "baseline_success", "baseline_low", "baseline_high", "baseline_episodes", "baseline_runs", "verdict",
               "recipe"]
    return pd.DataFrame(rows, columns=columns)


def _earlier(lead) -> str:
    return {EARLIER: " (earlier recipe)", UNVERIFIED: " (length unverified)"}.get(lead.get("recipe"), "")


def lead_section(leads: pd.DataFrame, improvements: pd.DataFrame, tier: str, ours: str = OURS) -> list[str]:
    """The markdown of where `ours` beats each baseline of `leads` (`lead_table`), per scenario and across them
    (the probability of improvement of `improvements`)."""
    t = leads[leads["tier"] == tier]
    if t.empty:
        return []
    baselines = [b for b in LEAD_BASELINES if b in set(t["baseline"])]
    lines = [f"Where `{ours}` beats {' and '.join(f'`{b}`' for b in baselines)}: per scenario, *leads* when its "
             "success interval (95 %: Wilson over the episodes of all its training runs; for a cell of two or "
             "more runs, widened to a bootstrap over its runs and their episodes, so runs that disagree show) lies "
             "wholly above the other's, *trails* when wholly below, otherwise no difference is shown (intervals "
             "that overlap; a conservative reading). Across scenarios: the probability of improvement's interval "
             "above 0.5 (*leads*), below it (*trails*) or across it. A comparison marked (earlier recipe) "
             "includes a cell trained under an earlier recipe of the tier (its table's `recipe` column): read it "
             "as a comparison of two recipes, not of two observations; (length unverified): a cell whose training "
             "length is not known to be the current budget's.", ""]
    head = ["scenario", *[f"`{ours}` vs `{b}`" for b in baselines]]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for (task, scenario), g in t.groupby(["task", "scenario"], sort=False):
        by = {r["baseline"]: r for _, r in g.iterrows()}
        cells = [scenario_label(task, scenario)]
        for b in baselines:
            r = by.get(b)
            cells.append("-" if r is None else f"{r['verdict']}: {_pct(r['success'])} [{_pct(r['low'])}, "
                         f"{_pct(r['high'])}] vs {_pct(r['baseline_success'])} [{_pct(r['baseline_low'])}, "
                         f"{_pct(r['baseline_high'])}]{_earlier(r)}")
        lines.append("| " + " | ".join(cells) + " |")
    imp = improvements[(improvements["tier"] == tier) & (improvements["score"] == "success")]
    agg = []
    for b in baselines:
        lead = t[t["baseline"] == b]
        won = [scenario_label(r["task"], r["scenario"]) + _earlier(r) for _, r in lead.iterrows()
               if r["verdict"] == "leads"]
        lost = [scenario_label(r["task"], r["scenario"]) + _earlier(r) for _, r in lead.iterrows()
                if r["verdict"] == "trails"]
        text = (f"over `{b}`: leads on {len(won)} of {len(lead)} scenarios" + (f" ({', '.join(won)})" if won else "")
                + (f", trails on {len(lost)} ({', '.join(lost)})" if lost else ""))
        p = imp[imp["baseline"] == b]
        if not p.empty:
            r = p.iloc[0]
            across = "leads" if r["low"] > 0.5 else ("trails" if r["high"] < 0.5 else "no lead shown")
            text += (f"; across scenarios {across} (P(improvement) {r['probability']:.2f} [{r['low']:.2f}, "
                     f"{r['high']:.2f}])")
        agg.append(f"- {text}.")
    return [*lines, "", f"In short, `{ours}`:", "", *agg]


__all__ = ["BOOTSTRAP_REPS", "BOOTSTRAP_SEED", "LEAD_BASELINES", "MIN_SCENARIOS", "OURS", "SCORES", "Estimate",
           "ScoreMatrix", "aggregate_section", "aggregate_table", "bootstrap", "cell_interval", "cell_scores",
           "improvement", "improvement_batch", "improvement_table", "iqm", "iqm_batch", "lead_section", "lead_table",
           "method_order", "scenario_label", "score_matrices", "too_few_scenarios", "verdict"]
