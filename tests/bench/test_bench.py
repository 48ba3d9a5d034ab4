"""The benchmark: evaluation rows, the results log, Wilson intervals, the memory probe, plots and the page
(byte-identical rebuilds), the grid, resumable sweeps (a kill and a rerun; a Ray worker killed mid-cell)."""

import json
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import matplotlib.pyplot as plt
import numpy as np
import pytest

from sg_bench.bench import leaderboard
from sg_bench.bench import results as results_mod
from sg_bench.bench.evaluate import EVAL_SEED_BASE, EvalConfig, eval_seeds, evaluate, expert_factory
from sg_bench.bench.grid import (
    EXPERT_METHODS,
    LEARNED_METHODS,
    SCENARIOS,
    Cell,
    grid,
    resolve_methods,
    resolve_scenarios,
    resolve_tasks,
)
from sg_bench.bench.memory import MEMORY_PROBES, OutOfViewProbe
from sg_bench.bench.results import ResultsLog, current_rows, episode_key, summarize, to_frame, wilson
from sg_bench.bench.sweep import (
    EXPERT_STAGES,
    ExpertEvaluate,
    SweepContext,
    cell_table,
    read_state,
    run_cell,
    run_in_process,
)
from sg_bench.cli import main
from sg_bench.envs import ALL_IDS
from sg_bench.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
PB = "sg_bench/PineappleBowl-v0"


# ------------------------------------------------------------------ results
def test_wilson_interval_known_values():
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    with pytest.raises(ValueError, match="at least one episode"):
        wilson(0, 0)


def test_results_log_skips_a_cut_line_and_appends_after_it(tmp_path):
    log = ResultsLog(tmp_path / "r.jsonl")
    log.append({"a": 1})
    with open(log.path, "a") as f:
        f.write('{"a": 2, "cut')  # a killed writer
    assert log.rows() == [{"a": 1}]
    with open(log.path, "ab") as f:
        f.write(b"\xe2\x82\n")  # the cut line closed with bytes that are not UTF-8
    assert log.rows() == [{"a": 1}]
    log.append({"a": 3})
    assert log.rows() == [{"a": 1}, {"a": 3}]
    assert log.path.read_bytes().count(b"\n") == 3


def _fresh_parse(path):
    """What a reader with no cache sees: every whole line that is a JSON object."""
    out = []
    for line in path.read_bytes().splitlines(keepends=True):
        try:
            row = json.loads(line) if line.endswith(b"\n") else None
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            out.append(row)
    return out


def test_results_log_rereads_only_appends_and_notices_a_rewrite_or_replacement(tmp_path, monkeypatch):
    log = ResultsLog(tmp_path / "r.jsonl")
    for i in range(3):
        log.append({"seed": i})
    assert [r["seed"] for r in log.rows()] == [0, 1, 2]
    decoded = []
    real = results_mod.json.loads
    monkeypatch.setattr(results_mod.json, "loads", lambda b: decoded.append(b) or real(b))
    log.append({"seed": 3})
    assert [r["seed"] for r in log.rows()] == [0, 1, 2, 3] and len(decoded) == 1  # only the appended line
    assert log.done() == {episode_key({"seed": i}) for i in range(4)}
    log.rows()[0]["seed"] = 99  # a caller's edit of a returned row does not reach the cache
    assert log.rows()[0]["seed"] == 0
    # The same size and a changed prefix (an in-place edit), a cut file, another file moved over it: all reread.
    text = log.path.read_text()
    log.path.write_text(text.replace('"seed": 1', '"seed": 7'))
    assert [r["seed"] for r in log.rows()] == [0, 7, 2, 3] == [r["seed"] for r in _fresh_parse(log.path)]
    log.path.write_text(text.splitlines(keepends=True)[0])
    assert [r["seed"] for r in log.rows()] == [0]
    other = tmp_path / "other.jsonl"
    other.write_text('{"seed": 5}\n{"seed": 6}\n')
    os.replace(other, log.path)
    assert [r["seed"] for r in log.rows()] == [5, 6]
    log.path.unlink()
    assert log.rows() == [] and log.done() == set()


def _parity(row):
    return None if row.get("skip") else row["seed"] % 2


def test_results_log_grouped_follows_appends_and_rewrites(tmp_path):
    log = ResultsLog(tmp_path / "r.jsonl")
    assert log.grouped(_parity) == {}  # no file yet
    for i in range(3):
        log.append({"seed": i})
    log.append({"seed": 4, "skip": True})
    assert {k: [r["seed"] for r in v] for k, v in log.grouped(_parity).items()} == {0: [0, 2], 1: [1]}
    log.append({"seed": 5})
    log.append({"seed": 6})
    assert {k: [r["seed"] for r in v] for k, v in log.grouped(_parity).items()} == {0: [0, 2, 6], 1: [1, 5]}
    log.path.write_text('{"seed": 9}\n')  # rewritten: the groups start again from the new file
    assert {k: [r["seed"] for r in v] for k, v in log.grouped(_parity).items()} == {1: [9]}


def _append_many(path, k):
    log = ResultsLog(path)
    for i in range(50):
        log.append({"writer": k, "i": i, "pad": "x" * 3000})


def test_results_log_parallel_writers_never_interleave(tmp_path):
    path = tmp_path / "r.jsonl"
    procs = [mp.get_context("fork").Process(target=_append_many, args=(path, k)) for k in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    rows = ResultsLog(path).rows()
    assert len(rows) == 200
    assert sorted((r["writer"], r["i"]) for r in rows) == [(k, i) for k in range(4) for i in range(50)]


def _rows(method, done, num=2, task="PineappleBowl", scenario="default", tier="quick"):
    names = ["pick", "place"] if num == 2 else [f"s{k}" for k in range(num)]
    return [{"task": task, "scenario": scenario, "method": method, "tier": tier, "train_seed": None,
             "seed": EVAL_SEED_BASE + i, "subtasks_completed": d, "num_subtasks": num, "success": d == num,
             "steps": 100 + i, "truncated": d < num, "env_ms": 4.0, "perception_ms": 0.5, "policy_ms": 1.0,
             "reset_ms": 1.0, "wall_s": 0.5, "subtask_names": names, "subtask_success": [k < d for k in range(num)],
             "memory_subtask": names[-1], "memory_object": "bowl", "out_of_view_steps": 10 + 5 * i,
             "env_id": PB, "env_kwargs": {}, "config_hash": f"h-{method}", "command": f"sg-bench test {method}",
             "git_commit": "0" * 40, "git_dirty": False, "machine": "test", "python": "3", "sg_bench_version": "0"}
            for i, d in enumerate(done)]


def test_a_cells_cost_is_its_checkpoints_training_cpu_and_its_evaluation_time(tmp_path):
    import pandas as pd

    from sg_bench.bench.leaderboard import _cost, with_curve_costs

    rows = []
    for seed, cpu_s, steps in ((0, 600.0, 12_000), (1, 900.0, 29_637)):
        for r in _rows("scene_graph", [2, 1, 0]):
            rows.append(r | {"train_seed": seed,
                             "config": {"policy": {"checkpoint_cpu_s": cpu_s, "checkpoint_step": steps}}})
    s = summarize(to_frame(rows)).iloc[0]
    assert s["train_cpu_minutes"] == pytest.approx((600 + 900) / 60), "each seed's checkpoint once"
    assert s["train_steps"] == [12_000, 29_637], "each training length once"
    assert _cost(s) == "12k, 29637 / 25 / 0"
    assert s["eval_minutes"] == pytest.approx(6 * 0.5 / 60)
    older = summarize(to_frame(_rows("rgb", [2, 1]))).iloc[0]
    assert older["train_cpu_minutes"] is None, "rows that do not say leave it unknown, not zero"
    assert older["train_steps"] == [] and _cost(older) == "- / - / 0"
    # the learning curves of the cells' own runs fill in what the rows do not hold
    summary = summarize(to_frame([r | {"train_seed": 0} for r in _rows("rgb", [2, 1])]))
    curves = tmp_path / "curves.csv"
    pd.DataFrame([{"tier": "quick", "task": "PineappleBowl", "scenario": "default", "method": "rgb", "seed": 0,
                   "current": c, "step": st, "cpu_minutes": m}
                  for c, st, m in ((True, 2000, 7.0), (True, 4000, 12.5), (False, 8000, 99.0))]).to_csv(curves)
    filled = with_curve_costs(summary, curves).iloc[0]
    assert (filled["train_cpu_minutes"], filled["train_cpu_from"]) == (12.5, "learning curves")
    assert with_curve_costs(summary, tmp_path / "none.csv").iloc[0]["train_cpu_from"] is None


def test_a_tiers_cost_sums_the_cells_that_record_it_and_names_the_dearest():
    from sg_bench.bench.leaderboard import cost_summary

    rows = [r | {"train_seed": seed, "config": {"policy": {"checkpoint_cpu_s": cpu_s, "checkpoint_step": 12_000}}}
            for seed, cpu_s in ((0, 1800.0), (1, 3600.0)) for r in _rows("scene_graph", [2, 1, 0])]
    rows += [r | {"train_seed": 0} for r in _rows("rgb", [2, 1])]  # a learned cell whose rows predate its cost
    rows += _rows("expert_observed", [2, 2, 2, 2])
    st = summarize(to_frame(rows))
    (line,) = [x for x in cost_summary(st) if x]
    # scene_graph: 30 + 60 CPU minutes of training, 6 episodes of 0.5 s; rgb 2, the expert 4: 12 episodes, 6 s
    assert line.startswith("What these cells cost: training 1.5 CPU hours over the 1 of 2 learned cells")
    assert "evaluation 0.0 hours over all 3 cells" in line
    assert line.endswith("the dearest learned cell, PineappleBowl `scene_graph`, 0.8 hours per training seed (its "
                         "training and evaluation).")
    assert cost_summary(summarize(to_frame(_rows("expert_observed", [2])))) == [], "no learned cell, no line"


def test_summary_reaches_and_intervals():
    df = to_frame(_rows("scene_graph", [2] * 4 + [1] * 3 + [0] * 3))
    s = summarize(df).iloc[0]
    assert (s["episodes"], s["successes"]) == (10, 4)
    assert s["reached"] == pytest.approx([0.7, 0.4])
    assert s["none_done"] == pytest.approx(0.3)
    assert (s["ci_low"], s["ci_high"]) == pytest.approx(wilson(4, 10))
    assert s["reached_ci"][0] == pytest.approx(wilson(7, 10))
    assert s["seed_range"] == (EVAL_SEED_BASE, EVAL_SEED_BASE + 9)


def test_a_cell_pooling_training_seeds_shows_each_seeds_success():
    """Two training runs of one cell pool into one row (100 episodes, one interval); the seeds column keeps each
    run's own count, since the pooled interval says nothing of the spread between runs."""
    from sg_bench.bench.leaderboard import _table
    a, b = _rows("scene_graph", [2] * 1 + [0] * 9), _rows("scene_graph", [2] * 6 + [0] * 4)
    for r in a:
        r["train_seed"] = 0
    for r in b:
        r["train_seed"] = 1
    s = summarize(to_frame(a + b))
    assert s.iloc[0]["seed_success"] == [[0, 1, 10], [1, 6, 10]]
    assert (s.iloc[0]["episodes"], s.iloc[0]["successes"]) == (20, 7)
    line = _table(s)[2]
    assert line.split(" | ")[-4] == "0: 1/10, 1: 6/10"  # the columns end: train seeds, eval seeds, cost, recipe
    one = summarize(to_frame(a))
    assert _table(one)[2].split(" | ")[-4] == "0"


def test_perception_blame_is_reported_with_its_base_rate_in_successes():
    """A fault found in failed episodes means little when successful ones have it as often: the summary counts the
    audited successes with a fault, and the page's failure column says so."""
    from sg_bench.bench.leaderboard import _failures

    clean = {"never_detected": [], "identity_swaps": 0, "centroid_faults": []}
    rows = _rows("scene_graph", [2, 2, 2, 0, 0, 1])
    faults = [["giraffe"], ["giraffe"], [], ["giraffe"], [], []]
    for r, f in zip(rows, faults, strict=True):
        r["perception_errors"] = {**clean, "centroid_faults": f}
        r["failure"] = None if r["success"] else ("perception" if f else "policy")
    s = summarize(to_frame(rows)).iloc[0]
    assert (s["failed_perception"], s["failed_policy"]) == (1, 2)
    assert (s["successes_with_fault"], s["audited_successes"]) == (2, 3)
    assert _failures(s) == "1 / 2; faults in 2 of 3 successes too"
    unaudited = summarize(to_frame(_rows("rgb", [2, 0]))).iloc[0]
    assert unaudited["audited_successes"] == 0 and _failures(unaudited) == "0 / 0 (1 not audited)"


def test_episodes_the_env_truncated_for_unstable_physics_are_counted():
    """The row records the env's ``sim_unstable``; the summary counts such episodes and the failure column names
    them; rows from before the env reported it count as stable."""
    from sg_bench.bench.evaluate import episode_row
    from sg_bench.bench.leaderboard import _failures
    from sg_bench.envs.rollout import EpisodeRecord

    rec = EpisodeRecord(seed=1, steps=3, success=False, subtasks_completed=0, subtask_names=("pick", "place"),
                        subtask_success=(False, False), terminated=False, truncated=True, env_s=0.1,
                        perception_s=0.0, policy_s=0.0, reset_s=0.0, wall_s=0.1, final_info={"sim_unstable": True})
    cfg = EvalConfig(env_id=PB, method="rgb", obs_mode="state")
    assert episode_row(cfg, rec, None, {})["sim_unstable"] is True
    rows = _rows("rgb", [0, 0, 2, 1])
    rows[0]["sim_unstable"], rows[1]["sim_unstable"] = True, False  # the other two: older rows, no column
    s = summarize(to_frame(rows)).iloc[0]
    assert s["failed_sim_unstable"] == 1
    assert _failures(s) == "0 / 0 (3 not audited); physics unstable in 1"


def test_a_cell_evaluated_again_under_a_new_config_counts_only_its_newest_rows(tmp_path):
    old = _rows("scene_graph", [0] * 5)
    new = [{**r, "config_hash": "h-retrained"} for r in _rows("scene_graph", [2] * 3)]
    other = _rows("rgb", [1] * 2)
    kept, superseded = current_rows(old + other + new)
    assert kept == other + new
    assert superseded == {("PineappleBowl", "default", "scene_graph", "quick", None): 5}
    log = ResultsLog(tmp_path / "results.jsonl")
    for row in old + other + new:
        log.append(row)
    leaderboard.build([log.path], tmp_path / "lb")
    text = (tmp_path / "lb" / "README.md").read_text()
    assert "| `scene_graph` | 3 | 100 % " in text
    assert "Superseded rows (5, kept in the log, not counted)" in text
    assert "- quick PineappleBowl `scene_graph`: 5 episodes" in text


def test_to_frame_refuses_foreign_rows():
    with pytest.raises(ValueError, match="lack the columns"):
        to_frame([{"env_id": PB, "seed": 0}])


# ------------------------------------------------------------------- plots
def test_stacked_bars_segments_are_the_paper_layout():
    df = to_frame(_rows("scene_graph", [2] * 4 + [1] * 3 + [0] * 3) + _rows("rgb", [2] * 1 + [1] * 8 + [0] * 1))
    summary = summarize(df)
    ax = leaderboard.stacked_bars(summary)
    bars = [p for p in ax.patches if p.get_width() == pytest.approx(0.7)]
    by_x = {}
    for p in bars:
        by_x.setdefault(round(p.get_x() + p.get_width() / 2), []).append((p.get_y(), p.get_height(), p.get_facecolor()))
    labels = [t.get_text().replace("\n", "_") for t in ax.get_xticklabels()]
    assert labels == ["rgb", "scene_graph"]  # fixed method order
    sg = sorted(by_x[1])
    assert [h for _, h, _ in sg] == pytest.approx([0.4, 0.3, 0.3])  # full task, stopped after pick, none done
    assert sg[-1][2][:3] == pytest.approx(plt.matplotlib.colors.to_rgb(leaderboard.NONE_DONE_COLOR))
    assert sg[0][2][:3] == pytest.approx(plt.matplotlib.colors.to_rgb(leaderboard.METHOD_COLORS["scene_graph"]))
    assert [h for _, h, _ in sorted(by_x[0])] == pytest.approx([0.1, 0.8, 0.1])
    plt.close(ax.figure)


def test_memory_horizon_bins_success_by_out_of_view_stretch():
    rows = _rows("scene_graph", [2] * 6) + _rows("rgb", [2, 2, 2, 1, 1, 1])
    ax = leaderboard.memory_horizon(to_frame(rows))
    lines = {c.get_label(): c.lines[0] for c in ax.containers}
    assert set(lines) == {"rgb", "scene_graph"}
    assert np.all(lines["scene_graph"].get_ydata() == 1.0)
    ys = lines["rgb"].get_ydata()
    assert ys[0] == 1.0 and ys[-1] == 0.0  # short stretches succeed, long ones fail
    plt.close(ax.figure)


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_leaderboard_rebuild_is_byte_identical_and_lists_missing_cells(tmp_path):
    log = ResultsLog(tmp_path / "results.jsonl")
    sg, rgb = _rows("scene_graph", [2, 2, 1, 0, 0]), _rows("rgb", [1, 1, 0, 2, 0], num=4, task="CleanTable",
                                                           scenario="num_toys=3")
    for rows, fingerprint in ((sg, "fp-sg"), (rgb, "fp-rgb")):  # the demo stores they were trained on
        for row in rows:
            row["config"] = {"policy": {"dataset_fingerprint": fingerprint}}
    for row in _rows("expert_privileged", [2] * 5) + sg + rgb:
        log.append(row)
    a, b = tmp_path / "a", tmp_path / "b"
    leaderboard.build([log.path], a)
    leaderboard.build([log.path], b)
    ta, tb = _tree(a), _tree(b)
    assert set(ta) >= {"README.md", "results.parquet", "results.csv", "summary.csv", "plots/quick_PineappleBowl.png",
                       "plots/quick_PineappleBowl_memory.png", "plots/quick_CleanTable.png"}
    assert ta == tb
    text = ta["README.md"].decode()
    assert "| `scene_graph` | 5 | 40 % [12 %, 77 %] | 60 % | 40 % | 40 % |" in text
    assert "sg-bench test scene_graph" in text
    assert "- PineappleBowl: `expert_observed`, `expert_memoryless`, `rgb`," in text
    assert "- FeedGiraffe:" not in text, "a task with no results is not listed as missing"
    assert "CleanTable (num_toys=3): `expert_privileged`" in text and "**num_toys=3**" in text
    assert "- `fp-sg`: `scene_graph`\n" in text and "- num_toys=3, `fp-rgb`: `rgb`\n" in text
    assert list(to_frame(log.rows())["dataset_fingerprint"].dropna().unique()) == ["fp-rgb", "fp-sg"]


# ------------------------------------------------------------------ memory
class FakeBase:
    object_names = {1: "pineapple", 2: "bowl"}
    camera_names = ("wrist",)

    def decisive_objects(self):
        return ("bowl",)

    def __init__(self, bowl_visible):
        self.vis, self.t = list(bowl_visible), 0

    def in_view(self, cam):
        return np.array([True, self.vis[self.t]])


class FakeEnv:
    def __init__(self, base):
        self.unwrapped = base


@dataclass
class FakeStep:
    info: dict


def test_out_of_view_probe_counts_the_longest_stretch_after_first_sight():
    vis = [False, False, True, False, False, False, True, False, False, False, False, False]
    base = FakeBase(vis)
    probe = OutOfViewProbe(FakeEnv(base), "PineappleBowl")
    info = {"subtask_names": ("pick", "place"), "subtask_success": np.array([False, False])}
    probe.on_reset(None, info)
    for t in range(1, 10):
        base.t = t
        done = t >= 9  # 'place' completes at step 9: later steps no longer count
        probe.on_step(FakeStep({**info, "subtask_success": np.array([True, done])}))
    assert probe.result() == {"memory_subtask": "place", "memory_object": "bowl", "out_of_view_steps": 3}
    never = OutOfViewProbe(FakeEnv(FakeBase([False] * 5)), "PineappleBowl")
    never.on_reset(None, info)
    assert never.result()["out_of_view_steps"] is None


def test_every_task_has_a_memory_probe_on_its_subtasks():
    for env_id in ALL_IDS:
        task = env_id.split("/")[1].rsplit("-v", 1)[0]
        env = gym.make(env_id, obs_mode="state")
        env.reset(seed=0)
        probe = MEMORY_PROBES[task]
        assert probe.subtask in env.unwrapped.subtask_names
        assert set(env.unwrapped.decisive_objects()) <= set(env.unwrapped.object_names.values())
        env.close()


# --------------------------------------------------------------- evaluate
def test_video_text_fits_the_frame_width():
    """A state policy's frame is the overview alone (256 px): the title shrinks to fit instead of running off."""
    import cv2

    from sg_bench.bench.evaluate import _put_text, _text_scale

    title = "CleanTable oracle_state seed 100000  t=800"
    scale = _text_scale([title, "[ ] store_toy_1"], 256, 256)
    assert cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, scale, 3)[0][0] <= 256 - 12
    assert _text_scale([title], 256, 1024) == 256 / 400  # a wide frame keeps the height's scale
    img = _put_text(np.zeros((256, 256, 3), np.uint8), [(title, (255, 255, 255))])
    ink = (img[:60] > 0).any(axis=(0, 2)).nonzero()[0]
    assert ink.min() < 12 and 200 < ink.max() < 250  # drawn, from the left margin to inside the right one
    assert _put_text(np.zeros((8, 8, 3), np.uint8), []).shape == (8, 8, 3)


def test_evaluate_expert_rows_resume_and_video(tmp_path):
    log = tmp_path / "r.jsonl"
    rows = evaluate(expert_factory("privileged"), PB, 2, method="expert_privileged", log=log, videos=1,
                    video_dir=tmp_path / "v", command="test")
    assert [r["seed"] for r in rows] == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1]
    for r in rows:
        assert r["success"] and r["subtasks_completed"] == 2 and r["subtask_success"] == [True, True]
        assert r["task"] == "PineappleBowl" and r["scenario"] == "default" and r["tier"] == "quick"
        assert r["env_ms"] > 0 and r["policy_ms"] > 0 and len(r["config_hash"]) == 12 and len(r["git_commit"]) == 40
        assert r["memory_object"] == "bowl" and 0 < r["out_of_view_steps"] < r["steps"]
        assert r["grasped"] == ["pineapple"] and r["episode_info"] == {}
        assert r["closest_m"]["pineapple"] < 0.03 < r["closest_m"]["bowl"]
    frames = imageio.mimread(rows[0]["video"])
    assert len(frames) == rows[0]["steps"] + 1 and frames[0].shape[0] >= 256
    assert "video" not in rows[1]
    lines = log.read_text().count("\n")
    again = evaluate(expert_factory("privileged"), PB, 2, method="expert_privileged", log=log)
    assert log.read_text().count("\n") == lines  # nothing rerun
    assert [r["steps"] for r in again] == [r["steps"] for r in rows]


def test_evaluate_on_worker_processes_logs_the_serial_rows(tmp_path):
    """workers=2: spawned processes, each with its own env and expert, append their rows as episodes end; the
    rows are the serial run's but for the timing columns, none is lost or repeated, the video is the first
    episode's, a rerun runs nothing. A factory that does not pickle is refused before anything runs, and an
    error in a worker reaches the caller with its message."""
    from functools import partial

    from sg_bench.envs.experts import make_expert

    def untimed(r):
        return {k: v for k, v in r.items() if not k.endswith(("_ms", "_s")) and k != "video"}

    serial = evaluate(expert_factory("observed"), PB, 3, method="expert_observed", command="test")
    log = tmp_path / "r.jsonl"
    rows = evaluate(expert_factory("observed"), PB, 3, method="expert_observed", log=log, command="test",
                    workers=2, videos=1, video_dir=tmp_path / "v")
    assert [untimed(r) for r in rows] == [untimed(r) for r in serial]
    assert sorted(r["seed"] for r in ResultsLog(log).rows()) == list(eval_seeds(3))  # each once, in the log
    assert Path(rows[0]["video"]).exists() and "video" not in rows[1] and "video" not in rows[2]
    lines = log.read_text()
    assert len(evaluate(expert_factory("observed"), PB, 3, method="expert_observed", log=log, workers=2)) == 3
    assert log.read_text() == lines  # nothing rerun
    other = tmp_path / "other.jsonl"
    with pytest.raises(ConfigError, match="pickles"):
        evaluate(lambda env: make_expert(env), PB, 2, log=other, workers=2)
    with pytest.raises(ValueError, match="omniscient"):
        evaluate(partial(make_expert, knowledge="omniscient"), PB, 2, log=other, workers=2)
    assert not other.exists()
    with pytest.raises(ConfigError, match="workers=0"):
        evaluate(expert_factory("observed"), PB, 2, workers=0)


def test_rows_record_the_commit_the_process_started_with(tmp_path, monkeypatch):
    """A sweep runs for hours while HEAD moves on: its rows record the commit read at the process's start."""
    from sg_bench import provenance as prov

    head = {"rev-parse": "a" * 40 + "\n", "status": ""}
    monkeypatch.setattr(prov, "_git", lambda *args: head[args[0]])
    prov._read.cache_clear()
    try:
        assert prov.provenance()["git_commit"] == "a" * 40 and prov.provenance()["git_dirty"] is False
        head.update({"rev-parse": "b" * 40 + "\n", "status": " M sg_bench/cli.py\n"})  # a commit during the run
        (row,) = evaluate(expert_factory("privileged"), PB, 1, method="expert_privileged", log=tmp_path / "r.jsonl",
                          command="test")
        assert (row["git_commit"], row["git_dirty"]) == ("a" * 40, False)
        assert prov.git_commit() == "a" * 40
        prov.provenance()["git_commit"] = "edited"
        assert prov.git_commit() == "a" * 40  # each call hands out a fresh dict
    finally:
        prov._read.cache_clear()


def test_evaluation_seeds_are_fixed_and_disjoint_from_training():
    assert eval_seeds(3) == (EVAL_SEED_BASE, EVAL_SEED_BASE + 1, EVAL_SEED_BASE + 2)
    assert min(eval_seeds(50)) > 3 * 400 + 20  # above any seed collection tries for 400 demos
    with pytest.raises(ConfigError, match="below EVAL_SEED_BASE"):
        evaluate(expert_factory("privileged"), PB, 2, seeds=(0, 1))
    with pytest.raises(ConfigError, match="knowledge"):
        expert_factory("omniscient")


def test_config_hash_changes_with_what_defines_the_cell():
    a = EvalConfig(PB, method="expert_privileged")
    assert a.hash == EvalConfig(PB, method="expert_privileged").hash
    assert a.hash != EvalConfig(PB, method="expert_privileged", tier="paper").hash
    assert a.hash != EvalConfig("sg_bench/CleanTable-v0", {"num_toys": 2}, method="expert_privileged").hash
    with pytest.raises(ConfigError, match="obs_mode='rgbd'"):
        EvalConfig(PB, graph_kwargs={})


def test_the_state_frame_is_recorded_beside_the_scenario_not_in_it():
    spot = "sg_bench/ThrowTrash-v0"
    world, body = EvalConfig(spot, method="oracle_state"), EvalConfig(spot, method="oracle_state", state_frame="body")
    assert "state_frame" not in world.to_dict()  # the world's default: the hashes of the rows logged before it
    assert (body.scenario, body.to_dict()["state_frame"]) == (world.scenario, "body") == ("default", "body")
    assert body.hash != world.hash
    with pytest.raises(ConfigError, match=r"state_frame='robot': use one of \('world', 'body'\)"):
        EvalConfig(spot, state_frame="robot")
    with pytest.raises(ConfigError, match="give the frame once"):
        EvalConfig(spot, {"state_frame": "body"}, state_frame="body")


def test_cli_evaluate_and_leaderboard(tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    assert main(["evaluate", "--expert", "privileged", "--env", "PineappleBowl-v0", "--episodes", "2",
                 "--results", str(res), "--quiet"]) == 0
    assert "success 100 %" in capsys.readouterr().out
    rows = ResultsLog(res).rows()
    assert rows[0]["command"] == (f"sg-bench evaluate --expert privileged --env {PB} --episodes 2 --seed 100000 "
                                  f"--tier quick --results {res}")
    assert main(["leaderboard", "--results", str(res), "--out", str(tmp_path / "lb")]) == 0
    assert "expert_privileged" in (tmp_path / "lb" / "README.md").read_text()
    assert main(["evaluate", "--expert", "privileged", "--episodes", "2", "--results", str(res)]) == 2
    assert "--expert needs --env" in capsys.readouterr().err


# ------------------------------------------------------------------- grid
def test_grid_covers_every_task_scenario_and_method():
    cells = grid(resolve_tasks("all"), resolve_methods("all"), "quick", 2)
    scenarios = sum(len(SCENARIOS[e]) for e in ALL_IDS)
    assert scenarios == 9  # seven tasks, Clean-Table three times
    assert len(cells) == scenarios * (len(EXPERT_METHODS) + 2 * len(LEARNED_METHODS))
    assert {c.seed for c in cells if c.is_expert} == {0}
    assert Cell("sg_bench/CleanTable-v0", "rgb", "quick", 1, (("num_toys", 2),)).name == \
        "quick/CleanTable/num_toys2/rgb/seed1"
    with pytest.raises(ConfigError, match="unknown task"):
        resolve_tasks("Pinapple")
    with pytest.raises(ConfigError, match="unknown method"):
        resolve_methods("scenegraph")


def test_grid_keeps_only_the_chosen_scenarios():
    tasks = resolve_tasks("PineappleBowl,CleanTable")
    assert resolve_scenarios("all", tasks) is None
    assert resolve_scenarios("num_toys2,num_toys=3", tasks) == ("num_toys=2", "num_toys=3")
    cells = grid(tasks, ("rgb",), "quick", 1, resolve_scenarios("num_toys2", tasks))
    assert [c.name for c in cells] == ["quick/CleanTable/num_toys2/rgb/seed0"]
    default = grid(tasks, ("rgb",), "quick", 1, ("default",))
    assert [c.name for c in default] == ["quick/PineappleBowl/default/rgb/seed0"]
    with pytest.raises(ConfigError, match=r"unknown scenario 'num_toys4'.*num_toys=1"):
        resolve_scenarios("num_toys4", tasks)
    with pytest.raises(ConfigError, match="unknown scenario 'num_toys2'"):
        resolve_scenarios("num_toys2", resolve_tasks("PineappleBowl"))


def test_an_env_built_otherwise_gets_its_own_scenario_label():
    of = results_mod.scenario_of
    assert of("sg_bench/ThrowTrash-v0", {}) == "default"
    assert of("sg_bench/CleanTable-v0", {"num_toys": 2}) == "num_toys=2"
    assert of("sg_bench/CleanTable-v0", {}) == "num_toys=random"
    # any other kwarg joins the label: such rows never share a leaderboard cell with the task's own scenarios
    assert of("sg_bench/ThrowTrash-v0", {"grip_in_proprio": True}) == "grip_in_proprio=True"
    assert of("sg_bench/CleanTable-v0", {"robot_visual": "visual", "num_toys": 2}) == "num_toys=2,robot_visual=visual"
    assert of("sg_bench/ThrowTrash-v0", {"grasp_mode": "physical", "base_controller": "learned"}) == \
        "base_controller=learned,grasp_mode=physical"


def test_learned_methods_are_the_agents_presets():
    from sg_bench.agents import METHODS

    assert set(LEARNED_METHODS) == set(METHODS)


# ------------------------------------------------------------------ sweeps
def _ctx(tmp_path, episodes=2):
    return SweepContext(root=str(tmp_path / "runs"), results=str(tmp_path / "r.jsonl"), episodes=episodes,
                        command="test")


def test_sweep_in_process_runs_then_skips(tmp_path):
    ctx = _ctx(tmp_path)
    cells = grid(resolve_tasks("PineappleBowl,ThrowTrash"), ("expert_privileged",), "quick", 1)
    out = run_in_process(cells, ctx, lambda c: EXPERT_STAGES, progress=False)
    assert [(o.status, o.ran) for o in out] == [("done", ["evaluate"])] * 2
    rows = ctx.log().rows()
    assert sorted((r["task"], r["seed"]) for r in rows) == sorted(
        (t, s) for t in ("PineappleBowl", "ThrowTrash") for s in eval_seeds(2))
    again = run_in_process(cells, ctx, lambda c: EXPERT_STAGES, progress=False)
    assert [(o.status, o.ran, o.skipped) for o in again] == [("done", [], ["evaluate"])] * 2
    assert len(ctx.log().rows()) == 4
    table = cell_table(cells, ctx, lambda c: EXPERT_STAGES)
    states = {line.split()[0]: (line.split()[1], line.split()[-1]) for line in table.splitlines()[1:]}
    assert states == {c.name: ("done", "2/2") for c in cells}
    more = cell_table(cells, _ctx(tmp_path, episodes=3), lambda c: EXPERT_STAGES)  # asking for more episodes
    assert {line.split()[1] for line in more.splitlines()[1:]} == {"partial"} and "2/3" in more


@dataclass(frozen=True)
class Boom:
    name: str = "boom"

    def applies(self, cell):
        return True

    def done(self, cell, ctx):
        return False

    def run(self, cell, ctx):
        raise RuntimeError("the stage broke")


def test_a_failing_stage_fails_its_cell_and_says_why(tmp_path):
    ctx = _ctx(tmp_path)
    cell = grid((PB,), ("expert_privileged",), "quick", 1)[0]
    out = run_cell(cell, ctx, (Boom(), ExpertEvaluate()))
    assert out.status == "failed" and out.error == "boom: RuntimeError: the stage broke"
    state = read_state(ctx, cell)
    assert state["status"] == "failed" and "the stage broke" in state["traceback"]
    assert ctx.log().rows() == []  # later stages did not run
    with pytest.raises(ConfigError, match="no stage applies"):
        run_cell(grid((PB,), ("rgb",), "quick", 1)[0], ctx, EXPERT_STAGES)


@dataclass(frozen=True)
class Marker:
    """A stage whose output is a file; `needs` is the marker whose presence makes this stage's result known."""
    name: str
    needs: str | None = None
    ran: list = None

    def applies(self, cell):
        return True

    def done(self, cell, ctx):
        return (Path(ctx.root) / self.name).exists() or bool(self.needs and (Path(ctx.root) / self.needs).exists())

    def run(self, cell, ctx):
        self.ran.append(self.name)
        Path(ctx.root).mkdir(parents=True, exist_ok=True)
        (Path(ctx.root) / self.name).touch()


def test_a_cell_whose_result_a_stage_resolves_skips_the_rest(tmp_path):
    # a store collected again on a fresh clone resolves the recipe whose evaluation is logged already: the cell
    # then neither trains nor evaluates again
    ctx = _ctx(tmp_path)
    cell = grid((PB,), ("rgb",), "quick", 1)[0]
    ran = []
    stages = (Marker("collect", ran=ran), Marker("train", ran=ran), Marker("evaluate", needs="collect", ran=ran))
    out = run_cell(cell, ctx, stages)
    assert out.status == "done" and out.ran == ["collect"] and out.skipped == ["train", "evaluate"]
    assert ran == ["collect"]
    fresh = SweepContext(root=str(tmp_path / "other"), results=ctx.results, episodes=2, command="test")
    ran.clear()
    plain = (Marker("collect", ran=ran), Marker("train", ran=ran), Marker("evaluate", ran=ran))
    assert run_cell(cell, fresh, plain).ran == ["collect", "train", "evaluate"] == ran  # nothing logged: all run


def test_a_cell_folder_refuses_a_second_results_log(tmp_path):
    ctx = _ctx(tmp_path)
    cells = grid((PB,), ("expert_privileged",), "quick", 1)
    assert [o.status for o in run_in_process(cells, ctx, lambda c: EXPERT_STAGES, progress=False)] == ["done"]
    before = read_state(ctx, cells[0])
    assert before["results"] == str((tmp_path / "r.jsonl").resolve())
    rerun = SweepContext(root=ctx.root, results=str(tmp_path / "diag.jsonl"), episodes=2, command="test")
    with pytest.raises(ConfigError,
                       match=r"belong to another results log; nothing was run(.|\n)*--root runs/diag/NAME"):
        run_in_process(cells, rerun, lambda c: EXPERT_STAGES, progress=False)
    out = run_cell(cells[0], rerun, EXPERT_STAGES)  # a direct caller (a Ray task) gets a failed outcome
    assert out.status == "failed" and "r.jsonl" in out.error and "diag.jsonl" in out.error
    assert read_state(ctx, cells[0]) == before and not (tmp_path / "diag.jsonl").exists()
    line = cell_table(cells, rerun, lambda c: EXPERT_STAGES).splitlines()[1]
    assert line.split()[1] == "foreign" and "--root runs/diag/NAME" in line
    own = SweepContext(root=str(tmp_path / "diag"), results=rerun.results, episodes=2, command="test")
    assert [o.status for o in run_in_process(cells, own, lambda c: EXPERT_STAGES, progress=False)] == ["done"]
    assert len(own.log().rows()) == 2 and len(ctx.log().rows()) == 2


def test_sweep_killed_mid_cell_resumes_without_duplicates(tmp_path):
    res, root = tmp_path / "r.jsonl", tmp_path / "runs"
    cmd = [sys.executable, "-m", "sg_bench.cli", "sweep", "--tasks", "PineappleBowl,FeedAnimals", "--methods",
           "expert_privileged", "--episodes", "4", "--results", str(res), "--root", str(root), "--quiet"]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(ResultsLog(res).rows()) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = ResultsLog(res).rows()
    assert 2 <= len(first) < 8  # killed inside the sweep: two cells x 4 episodes not all done
    state = json.loads(next(root.rglob("state.json")).read_text())
    assert state["status"] == "running"
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = ResultsLog(res).rows()
    keys = [(r["task"], r["seed"]) for r in rows]
    assert len(keys) == len(set(keys)) == 8
    assert rows[: len(first)] == first  # what was logged before the kill is kept, not redone
    assert "2/2 cells done" in out.stdout


# -------------------------------------------------------------------- ray
@dataclass(frozen=True)
class FirstTwoEpisodes:
    """Evaluate two episodes of the cell (so the kill below lands mid-cell, after rows were written)."""

    name: str = "first_two"

    def applies(self, cell):
        return True

    def done(self, cell, ctx):
        return sum(1 for r in ctx.log().rows() if r["task"] == cell.task) >= 2

    def run(self, cell, ctx):
        cfg = ExpertEvaluate().config(cell, ctx)
        evaluate(expert_factory("privileged"), cell.env_id, 2, config=cfg, log=ctx.log(), command=ctx.command)


@dataclass(frozen=True)
class KillWorkerOnce:
    """SIGKILL the worker process on the cell's first attempt (the marker file says it happened)."""

    marker: str
    name: str = "kill_once"

    def applies(self, cell):
        return True

    def done(self, cell, ctx):
        return Path(self.marker).exists()

    def run(self, cell, ctx):
        Path(self.marker).write_text(json.dumps({"pid": os.getpid(), "root": ctx.root, "results": ctx.results}))
        os.kill(os.getpid(), signal.SIGKILL)


def test_ray_worker_killed_mid_cell_is_retried_and_finishes(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    from ray import cloudpickle

    from sg_bench.bench.ray_runner import connect, run_on_ray

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.chdir(tmp_path)  # relative paths, as the CLI's defaults are: workers must get them resolved
    ctx = SweepContext(root="runs", results="r.jsonl", episodes=4, command="test")
    marker = tmp_path / "killed"
    stages = (FirstTwoEpisodes(), KillWorkerOnce(str(marker)), ExpertEvaluate())
    cells = grid((PB,), ("expert_privileged",), "quick", 1)
    connect("local", num_cpus=2)
    try:
        out = run_on_ray(cells, ctx, lambda c: stages, max_retries=1, progress=False)
    finally:
        ray.shutdown()
    assert marker.exists()  # the first attempt's worker was killed
    assert out[0].status == "done", out[0].error
    assert out[0].skipped == ["first_two", "kill_once"] and out[0].ran == ["evaluate"]  # the retry resumed
    seeds = [r["seed"] for r in ctx.log().rows()]
    assert sorted(seeds) == list(eval_seeds(4))  # no episode lost or repeated
    seen = json.loads(marker.read_text())
    assert seen["pid"] != os.getpid()
    assert (seen["root"], seen["results"]) == (str(tmp_path.resolve() / "runs"), str(tmp_path.resolve() / "r.jsonl"))


def test_a_cell_collects_builds_graphs_trains_and_evaluates_on_the_cpus_it_reserves(tmp_path, monkeypatch):
    from sg_bench.bench import learned

    seen = []
    monkeypatch.setattr(learned, "collect", lambda *a, workers, **k: seen.append(("collect", workers)))
    monkeypatch.setattr(learned, "build_graph_cache", lambda path, cfg, workers: seen.append(("graphs", workers))
                        or {"episodes": 0})
    monkeypatch.setattr(learned, "EpisodeStore", lambda path: type("S", (), {"episodes": lambda self: []})())
    monkeypatch.setattr(learned, "store_fingerprint", lambda store, names: "fp")
    monkeypatch.setattr(learned, "train", lambda *a, threads, **k: seen.append(("train", threads)))
    monkeypatch.setattr(learned, "checkpoint_eval", lambda *a, threads: seen.append(("load", threads))
                        or ("agent", "cfg"))
    monkeypatch.setattr(learned, "evaluate", lambda factory, *a, workers, **k: seen.append(
        ("evaluate", workers, factory if isinstance(factory, learned.CheckpointPolicy) else factory(None))))
    cell = grid((PB,), ("scene_graph",), "smoke", 1)[0]
    for cpus, workers in ((2.0, 2), (3.5, 3), (0.5, 1)):
        ctx = SweepContext(root=str(tmp_path / f"r{cpus}"), results=str(tmp_path / "r.jsonl"), cpus_per_cell=cpus)
        learned.data_dir(cell, ctx).mkdir(parents=True)
        learned.Collect().run(cell, ctx)
        learned.GraphFeatures().run(cell, ctx)
        learned.Train().run(cell, ctx)
        learned.CheckpointEvaluate().run(cell, ctx)
        # episodes on `workers` processes of one thread each, each loading the final snapshot; one: in-process
        policy = learned.CheckpointPolicy(str(learned.final_snapshot(cell, ctx))) if workers > 1 else "agent"
        assert seen[-5:] == [("collect", workers), ("graphs", workers), ("train", workers), ("load", workers),
                             ("evaluate", workers, policy)]


@pytest.mark.slow
def test_learned_cell_smoke_end_to_end_and_checkpoint_evaluate(tmp_path, capsys):
    """collect -> features -> train -> evaluate for one smoke-tier cell, then the same checkpoint through
    `sg-bench evaluate --checkpoint` (rows labelled by the checkpoint's own method, tier and training seed)."""
    from sg_bench.bench.learned import LEARNED_STAGES, final_snapshot

    ctx = _ctx(tmp_path, episodes=1)
    cell = grid((PB,), ("oracle_state",), "smoke", 1)[0]
    out = run_cell(cell, ctx, LEARNED_STAGES)
    assert out.status == "done", out.error
    assert out.ran == ["collect", "features", "train", "evaluate"]
    (row,) = ctx.log().rows()
    assert (row["method"], row["tier"], row["train_seed"], row["seed"]) == ("oracle_state", "smoke", 0, EVAL_SEED_BASE)
    assert row["config"]["policy"]["checkpoint_step"] == 20 and row["policy_ms"] > 0
    again = run_cell(cell, ctx, LEARNED_STAGES)
    assert again.ran == [] and again.skipped == ["collect", "features", "train", "evaluate"]
    res = tmp_path / "ckpt.jsonl"
    assert main(["evaluate", "--checkpoint", str(final_snapshot(cell, ctx)), "--episodes", "1", "--results", str(res),
                 "--quiet"]) == 0
    (ckpt_row,) = ResultsLog(res).rows()
    assert (ckpt_row["method"], ckpt_row["env_id"], ckpt_row["config_hash"]) == ("oracle_state", PB, row["config_hash"])
    assert ckpt_row["subtask_success"] == row["subtask_success"]  # same seed, same noise: the same episode
    assert ckpt_row["steps"] == row["steps"]
    assert ckpt_row["command"] == (f"sg-bench evaluate --checkpoint {final_snapshot(cell, ctx)} --episodes 1 "
                                   f"--seed 100000 --results {res}")  # no expert-only flags: they do not apply
    # on two processes, each loading the checkpoint (CheckpointPolicy pickles): the same episode and config
    par = tmp_path / "workers.jsonl"
    assert main(["evaluate", "--checkpoint", str(final_snapshot(cell, ctx)), "--episodes", "2", "--workers", "2",
                 "--results", str(par), "--quiet"]) == 0
    par_rows = sorted(ResultsLog(par).rows(), key=lambda r: r["seed"])
    assert [r["seed"] for r in par_rows] == list(eval_seeds(2)) and par_rows[0]["config_hash"] == row["config_hash"]
    assert (par_rows[0]["subtask_success"], par_rows[0]["steps"]) == (row["subtask_success"], row["steps"])
    assert "--workers" not in par_rows[0]["command"]  # the rows do not depend on it
    # the same weights executing a longer part of each window: another config, recorded; only inference fields
    ckpt, longer = str(final_snapshot(cell, ctx)), tmp_path / "longer.jsonl"
    assert main(["evaluate", "--checkpoint", ckpt, "--episodes", "1", "--set", "diffusion.n_action_steps=3",
                 "--results", str(longer), "--quiet"]) == 0
    (long_row,) = ResultsLog(longer).rows()
    assert long_row["config"]["policy"]["agent_config"]["diffusion"]["n_action_steps"] == 3
    assert row["config"]["policy"]["agent_config"]["diffusion"]["n_action_steps"] != 3
    assert long_row["config_hash"] != row["config_hash"] and "--set diffusion.n_action_steps=3" in long_row["command"]
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", ckpt, "--set", "diffusion.down_dims=[8,16]", "--results",
                 str(longer)]) == 2
    assert "only the inference-time fields" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--set", "diffusion.n_action_steps=3",
                 "--results", "leaderboard/results.jsonl"]) == 2
    assert "would stand for the cell" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--perception-noise", "mild", "--results", str(longer)]) == 2
    assert "observes no scene graph" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--perception-noise", "mild:blur", "--results", str(longer)]) == 2
    assert "kinds of error joined by '+'" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--perception-noise", "mild",
                 "--results", "leaderboard/results.jsonl"]) == 2
    assert "would stand for the cell" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--detector", "ground_truth", "--results", str(longer)]) == 2
    assert "observes no scene graph" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", ckpt, "--detector", "ground_truth",
                 "--results", "leaderboard/results.jsonl"]) == 2
    assert "would stand for the cell" in capsys.readouterr().err
    assert len(ResultsLog(longer).rows()) == 1  # the refused runs wrote nothing
    assert row["perception_noise"] is None and row["perception_detector"] is None  # a policy without a graph
    # a fresh clone: the results are committed, the store and the checkpoint are not; nothing is redone
    shutil.rmtree(ctx.root)
    fresh = run_cell(cell, ctx, LEARNED_STAGES)
    assert fresh.status == "done" and fresh.ran == [] and len(ctx.log().rows()) == 1
    assert not Path(ctx.root, "data").exists()


def test_a_learned_cell_whose_recipe_is_logged_is_done_without_its_checkpoint(tmp_path):
    """On a fresh clone the committed rows stand for the cell: same final-snapshot path and resolved agent
    config, every evaluation seed, any dataset fingerprint. A missing seed, another recipe or another training
    seed are not done, and a done cell skips collect, features and train (nothing on disk is needed)."""
    pytest.importorskip("torch")
    from sg_bench.agents.config import config_to_dict
    from sg_bench.bench.learned import LEARNED_STAGES, CheckpointEvaluate, agent_config, final_snapshot, recipe_logged

    ctx = _ctx(tmp_path, episodes=3)
    cell = grid((PB,), ("oracle_state",), "quick", 1)[0]

    def rows(cfg_dict, seeds, fingerprint="a" * 16, train_seed=0):
        policy = {"checkpoint": str(final_snapshot(cell, ctx)), "agent_config": json.loads(json.dumps(cfg_dict)),
                  "dataset_fingerprint": fingerprint}
        return [{"env_id": PB, "env_kwargs": {}, "method": "oracle_state", "tier": "quick", "train_seed": train_seed,
                 "config_hash": fingerprint, "seed": s, "config": {"policy": policy}} for s in seeds]

    recipe, seeds = config_to_dict(agent_config(cell, ctx)), eval_seeds(3)
    other = dict(recipe, train={**recipe["train"], "steps": recipe["train"]["steps"] + 1})

    def line(c):
        return cell_table([cell], c, lambda _: LEARNED_STAGES).splitlines()[1]

    stale = SweepContext(root=ctx.root, results=str(tmp_path / "stale.jsonl"), episodes=3, command="test")
    for r in rows(other, seeds):
        stale.log().append(r)
    assert line(stale).split()[1] == "earlier" and line(stale).endswith("0/3 (+3 other rows)")
    for r in rows(recipe, seeds[:2]):
        stale.log().append(r)
    assert line(stale).split()[1] == "partial" and line(stale).endswith("2/3 (+3 other rows)")
    log = ctx.log()
    for r in rows(recipe, seeds[:2]) + rows(recipe, seeds[2:], fingerprint="b" * 16):
        log.append(r)  # three seeds, but split over two trainings: neither covers the cell
    assert not recipe_logged(cell, ctx)
    for r in rows(other, seeds) + rows(recipe, seeds, fingerprint="c" * 16, train_seed=1):
        log.append(r)
    assert not recipe_logged(cell, ctx)
    for r in rows(recipe, seeds, fingerprint="d" * 16):
        log.append(r)
    assert recipe_logged(cell, ctx) and CheckpointEvaluate().done(cell, ctx)
    out = run_cell(cell, ctx, LEARNED_STAGES)
    assert out.status == "done" and out.ran == [] and out.skipped == ["collect", "features", "train", "evaluate"]
    assert not Path(ctx.root, "data").exists()
    assert line(ctx).split()[1] == "done" and line(ctx).endswith("3/3 (+6 other rows)")


def test_the_progress_view_says_how_far_a_running_learned_stage_has_got(tmp_path):
    """A running cell's line names its stage and how far it is (demos collected; steps trained, minutes and the
    latest in-training evaluation), skipping a half-written last CSV line; a dead process's cell is stopped."""
    pytest.importorskip("torch")
    from sg_bench.bench.learned import LEARNED_STAGES, train_dir

    ctx = _ctx(tmp_path)
    cell = grid((PB,), ("oracle_state",), "quick", 1)[0]
    state = ctx.cell_dir(cell) / "state.json"
    state.parent.mkdir(parents=True)

    def line(stage, pid=None):  # by default this process, which is alive
        state.write_text(json.dumps({"cell": cell.name, "status": "running", "stage": stage,
                                     "pid": os.getpid() if pid is None else pid}))
        return cell_table([cell], ctx, lambda c: LEARNED_STAGES).splitlines()[1]

    assert line("collect").endswith("now: collect 0/200 demos") and line("collect").split()[1] == "running"
    assert line("train").endswith("now: train step 0/8000")
    out = train_dir(cell, ctx)
    out.mkdir(parents=True)
    (out / "loss.csv").write_text("step,minutes,cpu_minutes,loss,lr,val_loss\n50,0.4,0.4,1.0,1e-4,\n"
                                  "600,5.2,5.0,0.1,1e-3,0.09\n650,5.6")
    (out / "evals.csv").write_text("step,minutes,cpu_minutes,episodes,success_rate,mean_subtasks,eval_cpu_minutes\n"
                                   "500,4.9,4.7,20,0.25,0.5,0.3\n")
    assert line("train").endswith("now: train step 600/8000, 5 min; in-training success 25% at step 500")
    dead = line("train", pid=2 ** 22 + 1)
    assert dead.split()[1] == "stopped" and dead.endswith("now: train step 600/8000, 5 min; in-training success 25% "
                                                          "at step 500")


def test_a_quick_ptp_cell_freezes_its_rgb_cells_encoder_and_waits_for_it(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    from sg_bench.agents.config import config_to_dict
    from sg_bench.bench.learned import Train, agent_config, final_snapshot, short_context_cell, train_dir

    ctx = _ctx(tmp_path)
    ptp = grid((PB,), ("ptp",), "quick", 1)[0]
    rgb = short_context_cell(ptp)
    assert rgb.method == "rgb" and rgb.env_id == ptp.env_id and rgb.tier == "quick"
    assert agent_config(ptp, ctx).encoder.frozen_from == str(final_snapshot(rgb, ctx))
    assert train_dir(ptp, ctx) != train_dir(rgb, ctx)
    with pytest.raises(ConfigError, match="sweep that cell first"):
        Train().run(ptp, ctx)
    policy = {"checkpoint": str(final_snapshot(rgb, ctx)), "agent_config": config_to_dict(agent_config(rgb, ctx))}
    for seed in eval_seeds(ctx.episodes):  # rgb's results committed from another machine, without its snapshot
        ctx.log().append({"env_id": PB, "env_kwargs": {}, "method": "rgb", "tier": "quick", "train_seed": 0,
                          "config_hash": "x", "seed": seed, "config": {"policy": policy}})
    # ... so the sweep trains rgb's run again (its recipe, its store, its folder), then PTP on the encoder it made;
    # meanwhile the progress view shows that run's steps, not PTP's
    import sg_bench.bench.learned as learned

    train_dir(rgb, ctx).mkdir(parents=True)
    (train_dir(rgb, ctx) / "loss.csv").write_text("step,minutes,cpu_minutes,loss,lr,val_loss\n700,6.2,6.0,0.1,1e-3,\n")
    steps = agent_config(rgb, ctx).train.steps
    assert Train().progress(ptp, ctx) == f"rgb run again for its encoder, step 700/{steps}, 6 min"

    calls = []

    def fake_train(cfg, data, out, *, threads, evaluations=True, progress):
        calls.append((cfg.method, str(out), threads, evaluations))
        if cfg.method == "rgb":
            final_snapshot(rgb, ctx).parent.mkdir(parents=True, exist_ok=True)
            final_snapshot(rgb, ctx).write_bytes(b"")

    monkeypatch.setattr(learned, "train", fake_train)
    Train().run(ptp, replace(ctx, cpus_per_cell=2))
    assert calls == [("rgb", str(train_dir(rgb, ctx)), 2, False), ("ptp", str(train_dir(ptp, ctx)), 2, True)]
    assert Train().progress(ptp, ctx) == f"step 0/{agent_config(ptp, ctx).train.steps}"
    assert agent_config(grid((PB,), ("ptp",), "paper", 1)[0], ctx).encoder.frozen_from == ""


# ------------------------------------------------------------ attribution
def _audited_expert_episode(env, seed=0, grasps=None, record_nodes=False):
    from sg_bench.bench.attribution import PerceptionAudit
    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode

    audit = PerceptionAudit(env, record_nodes=record_nodes)
    hooks = [audit] + ([grasps] if grasps is not None else [])
    rec = run_episode(env, make_expert(env), seed, on_step=[h.on_step for h in hooks],
                      on_reset=[h.on_reset for h in hooks])
    return rec, audit


def test_perception_audit_finds_no_fault_in_ground_truth_perception_and_blames_a_shifted_centroid():
    from sg_bench.bench.attribution import GraspProbe
    from sg_bench.envs.tabletop.feed_animals import DIET
    from sg_bench.wrappers import SceneGraphObservation

    env = SceneGraphObservation(gym.make("sg_bench/FeedAnimals-v0", image_size=64))
    grasps = GraspProbe(env)
    rec, audit = _audited_expert_episode(env, grasps=grasps, record_nodes=True)
    res = audit.result(rec.success)
    held = grasps.result()  # the expert takes the animal's fruit and only that
    animal = held["episode_info"]["animal"]
    assert held["grasped"] == [DIET[animal]] and held["closest_m"][DIET[animal]] < 0.03
    errors = res["perception_errors"]
    assert rec.success and res["failure"] is None
    # the animal that is not on the table is named by the instruction but never in view: absent, not missed
    assert errors["never_detected"] == [] and errors["identity_swaps"] == 0 and errors["centroid_faults"] == []
    assert all(n <= 0.1 * errors["visible_steps"][k] for k, n in errors["centroid_error_steps"].items())
    assert errors["visible_steps"]["apple"] > 10 and 0 < errors["max_centroid_error_m"]["apple"] < 0.05
    assert audit.result(False)["failure"] == "policy"
    # the per-node records are the evidence behind the counts: one per visible step of each compact object
    records = audit.node_records
    for name, worst in errors["max_centroid_error_m"].items():
        mine = [r for r in records if r.object == name]
        assert len(mine) == errors["visible_steps"][name] and round(max(r.error_m for r in mine), 4) == worst
        assert sum(r.error_m > 0.05 for r in mine) == errors["centroid_error_steps"].get(name, 0)
    assert any(r.held for r in records if r.object == DIET[animal]) and not any(r.held for r in records if r.object
                                                                                 != DIET[animal])
    assert all(r.pixels > 0 for r in records) and 0 < sum(r.at_border for r in records) < len(records)
    stage = audit.result(True, rec.steps)["perception_stage_ms"]
    assert set(stage) == {"detect", "associate", "features", "assemble", "entity_extraction_once"}
    assert all(v > 0 for v in stage.values()) and stage["features"] < 50

    class ShiftedCentroids(SceneGraphObservation):  # a perception fault: every centroid 10 cm off
        def _update(self, obs):
            out = super()._update(obs)
            for node in self.graph.nodes:
                node.centroid = node.centroid + np.array([0.1, 0.0, 0.0], np.float32)
            return out

    rec, audit = _audited_expert_episode(ShiftedCentroids(gym.make("sg_bench/FeedAnimals-v0", image_size=64)))
    res = audit.result(False)
    assert res["failure"] == "perception" and "apple" in res["perception_errors"]["centroid_faults"]


def test_grasp_probe_of_a_still_spot_holds_nothing_and_measures_from_the_grip_site():
    """A policy that never moves holds nothing; the probe's distances are from the grip site, between the jaws."""
    from sg_bench.bench.attribution import GraspProbe
    from sg_bench.envs.rollout import run_episode

    env = gym.make("sg_bench/ThrowTrash-v0", obs_mode="state", max_episode_steps=3)
    base, grasps = env.unwrapped, GraspProbe(env)

    class Still:
        def reset(self, seed=None):
            pass

        def act(self, obs, info):
            return np.zeros(env.action_space.shape, np.float32)

    rec = run_episode(env, Still(), 0, on_step=[grasps.on_step], on_reset=[grasps.on_reset])
    res = grasps.result()
    wrist = base.data.body("spot/arm_link_wr1").xpos
    assert rec.steps == 3 and res["grasped"] == [] and set(res["closest_m"]) == set(base.object_names.values())
    assert 0.1 < np.linalg.norm(base.grip_position() - wrist) < 0.3
    box = np.linalg.norm(base.data.body("box").xipos - base.grip_position())
    assert 0.3 < res["closest_m"]["box"] <= box  # the box starts out of reach; the closest is at most the last
    rows = _rows("oracle_state", [0, 0, 2])
    for r, held in zip(rows, [[], ["box"], ["box"]], strict=True):
        r["grasped"] = held
    s = summarize(to_frame(rows)).iloc[0]
    assert (s["failed_nothing_held"], s["failed_grasp_logged"]) == (1, 2)


def test_a_policy_without_perception_has_only_policy_failures():
    from sg_bench.bench.attribution import PerceptionAudit

    audit = PerceptionAudit(gym.make(PB, obs_mode="state"))
    audit.on_reset({}, {})
    assert audit.result(False) == {"failure": "policy", "perception_errors": None, "perception_stage_ms": None}
    assert audit.result(True)["failure"] is None


def test_demo_main_job_runs_end_to_end_and_prints_the_table(tmp_path, capsys):
    pytest.importorskip("torch")
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--methods", "expert_privileged,oracle_state", "--episodes", "2", "--quiet"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "| `expert_privileged` | 2 | 100 % " in text and "| `oracle_state` | 2 |" in text
    png = out / "leaderboard" / "plots" / "smoke_PineappleBowl.png"
    assert png.stat().st_size > 10_000 and (out / "leaderboard" / "README.md").exists()
    assert len(ResultsLog(out / "results.jsonl").rows()) == 4
    assert main(args) == 0  # a rerun resumes: nothing is evaluated twice
    assert len(ResultsLog(out / "results.jsonl").rows()) == 4


def test_demo_without_torch_says_what_to_install(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    assert main(["demo", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert 'pip install -e ".[agents,bench]"' in capsys.readouterr().err


def test_an_in_process_sweep_says_which_stage_each_cell_is_in(tmp_path, capsys):
    cells = grid(resolve_tasks("PineappleBowl"), ("expert_privileged",), "quick", 1)
    run_in_process(cells, _ctx(tmp_path, episodes=1), lambda c: EXPERT_STAGES, progress=True)
    out = capsys.readouterr()
    assert f"{cells[0].name}: evaluate (evaluation episodes on seeds 100000+)" in out.out + out.err


def test_plots_show_error_bars_on_dark_bars_coloured_swatches_and_break_lines_at_empty_bins():
    import matplotlib

    matplotlib.use("Agg")
    summary = summarize(to_frame(_rows("expert_privileged", [2] * 5) + _rows("scene_graph", [2, 2, 1, 0, 0])))
    ax = leaderboard.stacked_bars(summary)
    halos = [line for line in ax.lines if line.get_color() == "white"]
    assert halos, "every whisker has a white halo under it (the expert's bar is black)"
    swatch = ax.get_legend().get_patches()[0].get_facecolor()[:3]
    assert swatch == matplotlib.colors.to_rgb(leaderboard.METHOD_COLORS["scene_graph"]), "a method's colour, not grey"
    spread = (1, 2, 3, 100, 101, 102, 200, 201, 202, 300, 301, 302)
    rows = _rows("scene_graph", [2] * len(spread)) + _rows("rgb", [2, 2])
    for row, stretch in zip(rows, (*spread, 1, 302), strict=True):  # rgb: only at the two ends
        row.update(memory_subtask="place", memory_object="bowl", out_of_view_steps=stretch)
    ax = leaderboard.memory_horizon(to_frame(rows))
    assert any(np.isnan(np.asarray(line.get_ydata(), float)).any() for line in ax.lines), \
        "a method's empty bins are a gap in its line, not a segment across it"
    assert ax.get_legend().get_bbox_to_anchor().x0 > ax.get_window_extent().x1 - 1, "the legend is beside the data"
