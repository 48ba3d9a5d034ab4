"""The aggregate across scenarios: IQM and probability of improvement against values computed by hand, the
stratified bootstrap's intervals, pairwise comparisons on shared scenarios only, and the leaderboard's section,
CSV and plot."""

import imageio.v2 as imageio
import numpy as np
import pandas as pd
import pytest
from rliable import metrics

from sg_bench.bench import aggregate as ag
from sg_bench.bench.evaluate import EVAL_SEED_BASE
from sg_bench.bench.results import ResultsLog, to_frame
from sg_bench.cli import main
from sg_bench.errors import ConfigError


def _rows(method, task, successes, n=5, scenario="default", train_seed=None):
    """`n` episodes of a two-subtask cell: the first `successes` complete both subtasks, the rest only the first."""
    names = ["pick", "place"]
    return [{"task": task, "scenario": scenario, "method": method, "tier": "quick", "train_seed": train_seed,
             "seed": EVAL_SEED_BASE + i, "subtasks_completed": 2 if i < successes else 1, "num_subtasks": 2,
             "success": i < successes, "steps": 100, "truncated": i >= successes, "env_ms": 4.0,
             "perception_ms": 0.5, "policy_ms": 1.0, "reset_ms": 1.0, "wall_s": 0.5, "subtask_names": names,
             "subtask_success": [True, i < successes], "memory_subtask": "place", "memory_object": "bowl",
             "out_of_view_steps": 10 + i, "env_id": f"sg_bench/{task}-v0", "env_kwargs": {},
             "config_hash": f"h-{method}-{train_seed}", "command": f"sg-bench test {method}", "git_commit": "0" * 40,
             "git_dirty": False, "machine": "test", "python": "3", "sg_bench_version": "0"}
            for i in range(n)]


def _matrix(scores, method="m", scenarios=None):
    scores = np.asarray(scores, float)
    return ag.ScoreMatrix(method, tuple(scenarios or (f"s{j}" for j in range(scores.shape[1]))), scores)


# ------------------------------------------------------------------ statistics
def test_iqm_is_the_mean_of_the_middle_half():
    x = np.array([[0.0, 0.9, 0.3, 1.0], [0.5, 0.2, 0.8, 0.1], [0.6, 0.4, 0.05, 0.7], [0.95, 0.35, 0.15, 0.55]])
    by_hand = np.sort(x.ravel())[4:12].mean()  # 16 scores: drop the lowest four and the highest four
    assert by_hand == pytest.approx((0.2 + 0.3 + 0.35 + 0.4 + 0.5 + 0.55 + 0.6 + 0.7) / 8)
    assert ag.iqm(_matrix(x), reps=50).point == pytest.approx(by_hand)
    # the vectorised replicate statistic is rliable's, replicate by replicate
    reps = np.random.default_rng(1).random((20, 3, 5))
    assert ag.iqm_batch(reps) == pytest.approx([metrics.aggregate_iqm(r) for r in reps])


def test_probability_of_improvement_enumerated_by_hand():
    x = np.array([[1.0, 0.2], [0.5, 0.2]])  # 2 runs x 2 scenarios
    y = np.array([[0.5, 0.2], [0.0, 0.4]])
    # scenario 0: pairs (1, .5) (1, 0) (.5, .5) (.5, 0): three wins, one tie -> 3.5 / 4
    # scenario 1: pairs (.2, .2) twice tied, (.2, .4) twice lost -> 1 / 4
    by_hand = (3.5 / 4 + 1 / 4) / 2
    est, common = ag.improvement(_matrix(x, "x"), _matrix(y, "y"), reps=50)
    assert est.point == pytest.approx(by_hand) and common == ("s0", "s1")
    assert ag.improvement_batch(x[None], y[None]) == pytest.approx([by_hand])
    # on tables with ties and unequal run counts, the vectorised statistic is rliable's
    rng = np.random.default_rng(2)
    for _ in range(5):
        a, b = rng.integers(0, 4, (3, 6)) / 4, rng.integers(0, 4, (2, 6)) / 4
        assert ag.improvement_batch(a[None], b[None])[0] == pytest.approx(metrics.probability_of_improvement(a, b))


def test_interval_holds_the_estimate_and_shrinks_with_more_runs():
    rng = np.random.default_rng(3)
    widths = {}
    for runs in (3, 48):
        m = _matrix(rng.beta(2, 2, size=(runs, 4)))  # every scenario the same distribution: the runs vary
        est = ag.iqm(m, reps=2000, seed=0)
        assert est.low <= est.point <= est.high
        widths[runs] = est.high - est.low
    assert widths[48] < 0.5 * widths[3]
    again = ag.iqm(m, reps=2000, seed=0)
    assert (again.low, again.high) == (est.low, est.high)  # a fixed seed gives the same interval


def test_one_run_per_scenario_leaves_only_scenario_variation():
    one = _matrix([[0.1, 0.5, 0.9, 0.3]])
    runs_only = ag.iqm(one, reps=500, over_scenarios=False)
    assert runs_only.low == runs_only.high == pytest.approx(runs_only.point)  # nothing to draw within a scenario
    with_scenarios = ag.iqm(one, reps=500)
    assert with_scenarios.low < with_scenarios.point < with_scenarios.high


def test_score_matrices_keep_the_same_runs_in_every_scenario():
    rows = (_rows("scene_graph", "PineappleBowl", 4, train_seed=0)
            + _rows("scene_graph", "PineappleBowl", 2, train_seed=1)
            + _rows("scene_graph", "FeedGiraffe", 3, train_seed=0)
            + _rows("expert_privileged", "FeedGiraffe", 5))
    mats = ag.score_matrices(to_frame(rows), "quick")
    sg = mats["scene_graph"]
    assert sg.scenarios == ("FeedGiraffe", "PineappleBowl")
    assert sg.scores.tolist() == [[0.6, 0.8]]  # seed 0 in both; seed 1 of PineappleBowl set aside
    assert sg.left_out == ("PineappleBowl seed 1",)
    assert mats["expert_privileged"].scores.tolist() == [[1.0]]  # no training seed: one run
    subtasks = ag.score_matrices(to_frame(rows), "quick", "subtasks")["scene_graph"]
    assert subtasks.scores.tolist() == [[0.8, 0.9]]  # (3 * 2 + 2 * 1) / 10 and (4 * 2 + 1) / 10
    with pytest.raises(ConfigError, match="unknown score"):
        ag.score_matrices(to_frame(rows), "quick", "reward")


def test_a_scenario_missing_for_one_method_leaves_the_comparison():
    rows = (_rows("scene_graph", "PineappleBowl", 4) + _rows("scene_graph", "FeedGiraffe", 1)
            + _rows("rgb", "PineappleBowl", 2) + _rows("rgb", "CleanTable", 5, scenario="num_toys=1"))
    table = ag.improvement_table(to_frame(rows), reps=200)
    row = table[(table["score"] == "success") & (table["baseline"] == "rgb")].iloc[0]
    assert row["scenarios"] == 1
    assert row["probability"] == pytest.approx(1.0)  # PineappleBowl only: 0.8 > 0.4; FeedGiraffe's 0.2 not counted
    assert row["excluded"] == "FeedGiraffe; CleanTable (num_toys=1)"
    with pytest.raises(ConfigError, match="share no scenario"):
        ag.improvement(_matrix([[1.0]], "x", ["a"]), _matrix([[0.0]], "y", ["b"]))


# ------------------------------------------------------------------ the leaderboard
def test_leaderboard_writes_the_aggregate_section_csv_and_plot(tmp_path):
    # success rates: scene_graph 0.8 / 0.6, rgb 0.2 / 0.6 (PineappleBowl / FeedGiraffe); visible_objects on
    # PineappleBowl only (0.4)
    log = ResultsLog(tmp_path / "results.jsonl")
    for row in (_rows("scene_graph", "PineappleBowl", 4) + _rows("scene_graph", "FeedGiraffe", 3)
                + _rows("rgb", "PineappleBowl", 1) + _rows("rgb", "FeedGiraffe", 3)
                + _rows("visible_objects", "PineappleBowl", 2)):
        log.append(row)
    out = tmp_path / "lb"
    assert main(["leaderboard", "--results", str(log.path), "--out", str(out)]) == 0
    text = (out / "README.md").read_text()
    section = text[text.index("### Aggregate across scenarios"):text.index("### PineappleBowl")]
    assert "![quick aggregate](plots/quick_aggregate.png)" in section
    assert "**One training run per scenario** for every method here" in section
    # two scenarios: the IQM trims nothing and is the mean; resampling two scenarios gives 0.6, 0.7 or 0.8
    assert "| `scene_graph` | 2 | 1 | 70 % [60 %, 80 %] | 70 % | 85 % [80 %, 90 %] | 85 % |" in section
    # over rgb: PineappleBowl won (1), FeedGiraffe tied (0.5)
    assert "| `rgb` | 2 | 1 / 1 | 0.75 [0.50, 1.00] |" in section
    # one scenario is nothing to aggregate across: visible_objects stays in its task's table only
    assert "`visible_objects` |" not in section and "left out of a comparison" not in section
    assert ("Not in the aggregate (results on fewer than 2 scenarios; their cells are in the task tables): "
            "`visible_objects` (1 scenario).") in section
    assert "| `visible_objects` | 5 | 40 % [" in text[text.index("### PineappleBowl"):]
    csv = pd.read_csv(out / "aggregate.csv")
    assert "visible_objects" not in set(csv["method"])
    assert "visible_objects" not in set(pd.read_csv(out / "aggregate_improvement.csv")["baseline"])
    sg = csv[(csv["method"] == "scene_graph") & (csv["score"] == "success")].iloc[0]
    assert (sg["scenarios"], sg["runs"]) == (2, 1)
    assert (sg["iqm"], sg["iqm_low"], sg["iqm_high"], sg["mean"]) == pytest.approx((0.7, 0.6, 0.8, 0.7))
    pairs = pd.read_csv(out / "aggregate_improvement.csv")
    rgb = pairs[(pairs["baseline"] == "rgb") & (pairs["score"] == "success")].iloc[0]
    assert (rgb["probability"], rgb["low"], rgb["high"]) == pytest.approx((0.75, 0.5, 1.0))
    png = imageio.imread(out / "plots" / "quick_aggregate.png")
    assert png.shape[1] > 600 and png.std() > 0  # two panels, drawn


def test_where_the_scene_graph_leads_reads_the_wilson_intervals(tmp_path):
    # 20 episodes a cell. Wilson 95 % by hand (z = 1.96): 18/20 [0.699, 0.972], 17/20 [0.640, 0.948],
    # 5/20 [0.112, 0.469], 2/20 [0.028, 0.301], 15/20 [0.531, 0.888]
    assert ag.verdict(0.699, 0.972, 0.112, 0.469) == "leads"
    assert ag.verdict(0.028, 0.301, 0.531, 0.888) == "trails"
    assert ag.verdict(0.699, 0.972, 0.640, 0.948) == "no difference shown"
    log = ResultsLog(tmp_path / "results.jsonl")
    for row in (_rows("scene_graph", "PineappleBowl", 18, n=20) + _rows("visible_objects", "PineappleBowl", 5, n=20)
                + _rows("rgb", "PineappleBowl", 17, n=20) + _rows("scene_graph", "FeedGiraffe", 2, n=20)
                + _rows("visible_objects", "FeedGiraffe", 15, n=20)):
        log.append(row)
    out = tmp_path / "lb"
    assert main(["leaderboard", "--results", str(log.path), "--out", str(out)]) == 0
    leads = pd.read_csv(out / "leads.csv")
    got = {(r["task"], r["baseline"]): r for _, r in leads.iterrows()}
    assert set(got) == {("PineappleBowl", "visible_objects"), ("PineappleBowl", "rgb"),
                        ("FeedGiraffe", "visible_objects")}  # no rgb cell on FeedGiraffe: nothing to compare
    pb = got[("PineappleBowl", "visible_objects")]
    assert (pb["low"], pb["high"], pb["baseline_low"], pb["baseline_high"]) == pytest.approx(
        (0.699, 0.972, 0.112, 0.469), abs=1e-3)
    assert pb["verdict"] == "leads" and got[("PineappleBowl", "rgb")]["verdict"] == "no difference shown"
    fg = got[("FeedGiraffe", "visible_objects")]
    assert (fg["low"], fg["high"], fg["baseline_low"]) == pytest.approx((0.028, 0.301, 0.531), abs=1e-3)
    assert fg["verdict"] == "trails"
    text = (out / "README.md").read_text()
    section = text[text.index("### Where the scene graph leads"):text.index("### Aggregate across scenarios")]
    assert "| PineappleBowl | leads: 90 % [70 %, 97 %] vs 25 % [11 %, 47 %] | no difference shown: 90 % [70 %, " \
           "97 %] vs 85 % [64 %, 95 %] |" in section
    assert "| FeedGiraffe | trails: 10 % [3 %, 30 %] vs 75 % [53 %, 89 %] | - |" in section
    # across the two scenarios over visible_objects one won, one lost: P(improvement) 0.5, no lead
    assert ("over `visible_objects`: leads on 1 of 2 scenarios (PineappleBowl), trails on 1 (FeedGiraffe); across "
            "scenarios no lead shown (P(improvement) 0.50 [") in section


def test_a_lead_of_pooled_runs_that_disagree_is_not_shown(tmp_path):
    # scene_graph: two training runs of 20 episodes. Pooled, 20/40 (Wilson [0.352, 0.648]) lies above
    # visible_objects' 4/40 (one run; Wilson [0.040, 0.231]) either way; but runs of 20/20 and 0/20 say nothing
    # about which one the next run resembles, runs of 10/20 and 10/20 do.
    for runs, lead in (((10, 10), "leads"), ((20, 0), "no difference shown")):
        log = ResultsLog(tmp_path / f"{runs}.jsonl")
        for row in (_rows("scene_graph", "PineappleBowl", runs[0], n=20, train_seed=0)
                    + _rows("scene_graph", "PineappleBowl", runs[1], n=20, train_seed=1)
                    + _rows("visible_objects", "PineappleBowl", 4, n=40, train_seed=0)):
            log.append(row)
        out = tmp_path / f"lb{runs[0]}"
        assert main(["leaderboard", "--results", str(log.path), "--out", str(out)]) == 0
        r = pd.read_csv(out / "leads.csv").iloc[0]
        assert r["success"] == 0.5 and r["runs"] == 2 and r["baseline_runs"] == 1
        assert (r["baseline_low"], r["baseline_high"]) == pytest.approx((0.040, 0.231), abs=1e-3), "one run: Wilson"
        assert r["low"] <= 0.352 + 1e-3 and r["high"] >= 0.648 - 1e-3, "never narrower than the pooled Wilson"
        assert r["verdict"] == lead
        if lead != "leads":
            assert r["low"] == 0.0 and r["high"] == 1.0, "half the draws take one run twice: all or nothing"
    low, high = ag.cell_interval([[0, 7, 20]], 0.181, 0.567)
    assert (low, high) == (0.181, 0.567), "a cell of one run keeps its Wilson interval"
